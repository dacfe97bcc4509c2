# State of all payload slots, on `slots/state` (latched: reliable, transient local, depth 1).

std_msgs/Header header
SlotState[] slots               # eight entries, slot 1..8 in order
float64 total_load              # kg, sum of known load masses (declared, else estimated)
geometry_msgs/Vector3 load_torque   # N m, body FRD, predicted gravity torque of the loads at hover
float64 vane_authority_used     # 0..1, |roll/pitch load torque| / maximum vane torque (worst axis)
uint8 suggested_slot            # free slot that best balances the current loads (0: none free)
float64 estimated_disturbance_mass  # kg, total load mass implied by the ESO torque estimate
string last_event               # human-readable description of the last change
