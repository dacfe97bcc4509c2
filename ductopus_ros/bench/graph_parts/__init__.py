"""Parts of ``ductopus_ros.bench.graph`` (a package, so ``scripts/bench`` does not run them as
benchmarks of their own): ``counts`` (messages per process from the bag and the diagnostics
counters, controller modes from its log), ``report`` (the results table).
"""

#: the benchmark's rates and the processes it measures
CONTROL_HZ = 200.0
MOCAP_HZ = 120.0
SETPOINT_HZ = 50.0
CHAIN = ("mocap_ingest", "attitude_controller", "actuator_allocator", "slot_manager",
         "mavlink_bridge")
PROCS = ("sim",) + CHAIN + ("bag_record", "runner")
