# Electromagnet drive, on `slots/magnets`, from slot_manager to the MAVLink bridge or the sim.

std_msgs/Header header
float32[8] duty             # 0..1 PWM duty per slot, index 0 = slot 1; 0 releases
uint64 sequence             # increments on every change
