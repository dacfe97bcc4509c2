# Ductopus vehicle parameters, ROS 2 parameter-file form: `/**` applies to every node, so any
# node (in any namespace) started with `--ros-args --params-file config/ductopus.yaml` gets them.
# Units are SI unless stated. Values from the paper (ductopus-paper.tex) are marked (paper);
# values the paper identifies but does not print are marked ASSUMPTION — replace them with
# identified ones (`identify` writes a file of this form).
# ductopus_ros.core.util.params validates this file; its dataclass defaults equal these values.
/**:
  ros__parameters:
    body:
      mass_kg: 1.59                        # (paper) total take-off mass without payloads
      gravity_m_s2: 9.81
      inertia_kg_m2: [0.02, 0.02, 0.03]    # Ixx, Iyy, Izz about the CG, FRD. ASSUMPTION
      inertia_products_kg_m2: [0.0, 0.0, 0.0]  # Ixy, Ixz, Iyz (paper assumes diagonal J)
    rotor:                                 # 1 = upper, 2 = lower, contra-rotating
      c_tz: [9.8e-6, 9.4e-6]               # N/(rad/s)^2, T = C_Tz1 W1^2 + C_Tz2 W2^2. ASSUMPTION (hover ~900 rad/s)
      c_mz: [1.6e-7, -1.7e-7]              # N m/(rad/s)^2, tau_z = C_Mz1 W1^2 + C_Mz2 W2^2; opposite signs. ASSUMPTION
      speed_min_rad_s: 150.0               # idle speed while armed
      speed_max_rad_s: 1400.0              # 2814 1100 kV on 4S under load. ASSUMPTION
      time_constant_s: 0.03                # first-order speed lag. ASSUMPTION
    vane:
      c_m_delta: 0.0014                    # (paper) N m per vane unit: tau_x = C_Mdelta * ddelta_x
      deflection_max: 85.7                 # vane units; 0.0014 * 85.7 = 0.12 N m, the paper's maximum vane torque.
                                           # The paper does not state the deflection unit: keep both numbers.
      unit_deg: 0.35                       # servo degrees per vane unit. ASSUMPTION (85.7 units = 30 deg)
      l2_over_l1: 0.0                      # vane yaw coupling row of the moment matrix (cancels in the paper's allocation)
      servo_time_constant_s: 0.02          # ASSUMPTION
      servo_rate_max: 860.0                # vane units/s. ASSUMPTION (0.1 s per 30 deg)
      hover_speed_ref_rad_s: 900.0         # rotor speed at which C_Mdelta was identified
      airspeed_scaling: true               # plant: vane torque ~ (W/W_ref)^2 (outlet airspeed squared)
    slots:                                 # numbered 1..8 counter-clockwise seen from above, slot 1 at the nose
      count: 8
      contact_radius_m: 0.135              # l_3, contact point to body z axis. ASSUMPTION (l_3 + l_p = 0.175 m, paper's 70 g example)
      load_lever_m: 0.04                   # l_p. ASSUMPTION
      contact_spacing_m: 0.02              # l_e. ASSUMPTION
      mount_height_m: 0.0                  # load CG height relative to vehicle CG (FRD z, down positive)
      module_mass_kg: 0.015                # (paper) mounting module
    magnet:                                # hold model of Sec. IV, calibrated to the paper's 60 g / 110 g
      force_full_duty_n: 1.766             # effective attraction at duty 1 through the mounting gap
      friction_coefficient: 0.5            # k_f. ASSUMPTION
      hold_share: 0.5                      # G_pa / G_p per magnet. ASSUMPTION
      pair_efficiency: 0.9167              # two magnets on one load hold 110 g, not 2 x 60 g (paper)
      release_decay_s: 0.05                # field decay after release. ASSUMPTION
      force_duty_exponent: 1.0
