# One electromagnet payload slot. Slots are numbered 1..8 counter-clockwise seen from above,
# slot 1 at the nose.

uint8 MAGNET_OFF=0
uint8 MAGNET_PULL_IN=1      # full duty for the pull-in time after magnetising
uint8 MAGNET_HOLD=2         # reduced hold duty
uint8 MAGNET_FAULT=3        # the board did not confirm the command

uint8 LOAD_NONE=0           # no load known on this slot
uint8 LOAD_EXPECTED=1       # magnetised with a declared load, not yet seen
uint8 LOAD_ATTACHED=2       # a load is held (declared or estimated)
uint8 LOAD_DROPPED=3        # a load vanished while the magnet was on (unexpected drop)

uint8 slot                  # 1..8
uint8 magnet                # MAGNET_* constant
uint8 load                  # LOAD_* constant
float32 duty                # 0..1, PWM duty commanded now
float64 declared_mass       # kg, as declared by the operator (NaN: not declared)
float64 estimated_mass      # kg, from the ESO disturbance estimate (NaN: no estimate)
uint8 paired_slot           # 0, or the adjacent slot sharing this slot's load
float64 capacity            # kg, hold capacity of this slot (single or paired) at hold duty
float64 azimuth             # rad, slot position counter-clockwise from the nose seen from above
