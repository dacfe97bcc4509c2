# The naive placement: the paper's 25/35/45/65 g loads on four ADJACENT slots (1, 2, 3, 4) going
# counter-clockwise. Together they would need ~0.2 N m of vane torque (115 g at 0.175 m) against
# the 0.12 N m the vanes have (paper Sec. IV-B, VI-A), so the slot manager must refuse the
# magnetise that would break the balance limit — with the reason — and the runner must not hand
# that load over. `expect: refused`: the run passes only if a placement is refused, and then the
# vehicle lands with the loads it already holds (nothing is released).
scenario:
  name: unbalanced
  description: >
    25/35/45/65 g on adjacent slots 1-4; the slot manager must refuse the placement that exceeds
    the vane authority, and it must not be flown.
  expect: refused
  thrust_mode: altitude
  hover_altitude_m: 1.0
  setpoint_rate_hz: 50
  steps:
    - stage: {name: I, label: take-off}
    - wait: {duration_s: 1.0}
    - arm: {}
    - takeoff: {altitude_m: 1.0, duration_s: 3.0}
    - hover: {duration_s: 1.5}
    - stage: {name: II, label: 25 g on slot 1}
    - slot_set: {slot: 1, mass_g: 25}
    - attach: {mass_g: 25, settle_s: 2.0}
    - stage: {name: III, label: 35 g on slot 2}
    - slot_set: {slot: 2, mass_g: 35}
    - attach: {mass_g: 35, settle_s: 2.0}
    - stage: {name: IV, label: 45 g on slot 3}
    - slot_set: {slot: 3, mass_g: 45}
    - attach: {mass_g: 45, settle_s: 2.0}
    - stage: {name: V, label: 65 g on slot 4}
    - slot_set: {slot: 4, mass_g: 65}
    - attach: {mass_g: 65, settle_s: 2.0}
    - doublet: {axis: roll, amplitude_deg: 8, duration_s: 2.0}
    - hover: {duration_s: 1.0}
    - land: {duration_s: 3.0}
    - disarm: {}
