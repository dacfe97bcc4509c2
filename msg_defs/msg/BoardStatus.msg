# Health of the link to the flight board, on `board/status`, from mavlink_bridge (or the sim).

std_msgs/Header header
bool link_up                # board heartbeats arriving within the timeout
bool armed                  # board reports armed (HEARTBEAT base_mode)
float32 battery_voltage     # V (NaN: unknown)
float32 battery_current     # A (NaN: unknown)
float32 battery_remaining   # 0..1 (NaN: unknown)
float64 rtt                 # s, last round-trip time (TIMESYNC or COMMAND_LONG/ACK), NaN unknown
float64 heartbeat_age       # s since the last board heartbeat
uint64 received             # MAVLink frames received
uint64 dropped              # frames missing by sequence gaps
uint64 bad_frames           # CRC errors and undecodable bytes
uint64 signature_rejected   # unsigned or wrongly signed frames rejected (signing required)
uint64 command_retries      # COMMAND_LONG retransmissions
uint64 command_failures     # commands given up after the retry limit
uint64 actuator_frames_sent # SET_ACTUATOR_CONTROL_TARGET frames sent
bool signing                # MAVLink 2 signing enabled
uint8 board_system_id      # MAVLink system id of the board (0: none seen yet)
float32[8] magnet_duty_reported  # 0..1 per slot as the board reports (SERVO_OUTPUT_RAW), NaN unknown
uint8 magnet_fault_mask        # bit k set: slot k+1's last magnet command was not confirmed by the board after the retries
