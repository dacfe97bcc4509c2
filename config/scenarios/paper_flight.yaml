# The paper's flight experiment (Sec. VI-B, Figs. 11-12) as a scenario for `scenario_runner`.
#
# Stage I: take-off and free manoeuvres (attitude steps, doublets and sweeps on all three axes).
# Stages II-V: at hover a person hands 25, 35, 45 and 65 g loads (10/20/30/50 g weights in the
# paper's 15 g mounting module) onto the slots the slot manager suggests, each followed by a
# manoeuvre (the 65 g load, over one magnet's ~60 g hold, on two adjacent magnets). Loads are spread round the duct (the paper's recommendation, Sec. IV-B): four adjacent
# slots would put ~0.2 N m of load torque on a vehicle with 0.12 N m of vane authority, which the
# slot manager refuses (see unbalanced.yaml). Stage VI: every remaining slot is loaded and the final
# manoeuvre is flown. One over-capacity request (80 g on one magnet, > the ~60 g hold) is made on
# the way and must be refused.
#
# Steps: see ductopus_ros/core/offline/scenario.py for every kind and field. Angles in degrees, masses in g.
scenario:
  name: paper_flight
  description: >
    Take-off and free manoeuvres, then 25/35/45/65 g loads handed onto suggested slots at hover
    with a manoeuvre after each, then all remaining slots loaded and a final manoeuvre.
  expect: completed
  thrust_mode: altitude          # the controller's altitude hold rejects the added mass
  hover_altitude_m: 1.0
  setpoint_rate_hz: 50
  criteria:                      # pass criteria, checked on every attach
    attach_peak_deviation_deg: 3.0
    attach_recovery_s: 1.0
    recovery_threshold_deg: 0.5
    loads_stay_attached: true
  steps:
    - stage: {name: I, label: take-off and free manoeuvres}
    - wait: {duration_s: 1.0}
    - arm: {}
    - takeoff: {altitude_m: 1.0, duration_s: 3.0}
    - hover: {duration_s: 2.0}
    - doublet: {axis: roll, amplitude_deg: 10, duration_s: 2.0}
    - hover: {duration_s: 1.0}
    - doublet: {axis: pitch, amplitude_deg: 10, duration_s: 2.0}
    - hover: {duration_s: 1.0}
    - step: {axis: yaw, amplitude_deg: 20, duration_s: 2.0}
    - hover: {duration_s: 1.5}
    - sweep: {axis: roll, amplitude_deg: 6, f0_hz: 0.3, f1_hz: 1.2, duration_s: 4.0}
    - sweep: {axis: pitch, amplitude_deg: 6, f0_hz: 0.3, f1_hz: 1.2, duration_s: 4.0}
    - hover: {duration_s: 1.5}

    - stage: {name: II, label: 25 g load (10 g weight + module)}
    - slot_set: {slot: suggested, mass_g: 25}
    - attach: {mass_g: 25, settle_s: 3.0}
    - expect_refusal: {slot: suggested, mass_g: 80}   # over one magnet's ~60 g hold
    - doublet: {axis: roll, amplitude_deg: 8, duration_s: 2.0}
    - doublet: {axis: pitch, amplitude_deg: 8, duration_s: 2.0}
    - hover: {duration_s: 1.5}

    - stage: {name: III, label: 35 g load (20 g weight + module)}
    - slot_set: {slot: suggested, mass_g: 35}
    - attach: {mass_g: 35, settle_s: 3.0}
    - doublet: {axis: pitch, amplitude_deg: 8, duration_s: 2.0}
    - step: {axis: yaw, amplitude_deg: 15, duration_s: 1.5}
    - hover: {duration_s: 1.5}

    - stage: {name: IV, label: 45 g load (30 g weight + module)}
    - slot_set: {slot: suggested, mass_g: 45}
    - attach: {mass_g: 45, settle_s: 3.0}
    - doublet: {axis: roll, amplitude_deg: 8, duration_s: 2.0}
    - sweep: {axis: pitch, amplitude_deg: 5, f0_hz: 0.3, f1_hz: 1.0, duration_s: 3.0}
    - hover: {duration_s: 1.5}

    - stage: {name: V, label: 65 g load (50 g weight + module) on two adjacent magnets}
    # 65 g is over one magnet's ~60 g hold (Sec. IV): it goes on the suggested slot and the
    # neighbour that balances best, two magnets holding ~110 g together.
    - slot_set: {slot: suggested, paired_slot: suggested, mass_g: 65}
    - attach: {mass_g: 65, settle_s: 3.0}
    - doublet: {axis: roll, amplitude_deg: 8, duration_s: 2.0}
    - doublet: {axis: pitch, amplitude_deg: 8, duration_s: 2.0}
    - hover: {duration_s: 1.5}

    - stage: {name: VI, label: all remaining slots loaded (25 g each)}
    - slot_set: {slot: suggested, mass_g: 25}
    - attach: {mass_g: 25, settle_s: 2.0}
    - slot_set: {slot: suggested, mass_g: 25}
    - attach: {mass_g: 25, settle_s: 2.0}
    - slot_set: {slot: suggested, mass_g: 25}
    - attach: {mass_g: 25, settle_s: 2.0}
    - doublet: {axis: roll, amplitude_deg: 8, duration_s: 2.0}
    - doublet: {axis: pitch, amplitude_deg: 8, duration_s: 2.0}
    - step: {axis: yaw, amplitude_deg: 15, duration_s: 1.5}
    - sweep: {axis: roll, amplitude_deg: 5, f0_hz: 0.3, f1_hz: 1.0, duration_s: 3.0}
    - hover: {duration_s: 1.5}
    - land: {duration_s: 3.0}
    - disarm: {}
