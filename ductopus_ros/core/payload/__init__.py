"""Payload management: the eight electromagnet slots and attached-load estimation.

* ``slot_manager``  :class:`SlotManager`, the object the slot_manager node wraps: ties the parts
  below to one slot table, hit-and-hold magnet drive, parameter changes, published views
* ``slot_params``   :class:`SlotManagerParams` (``config/slot_manager.yaml``)
* ``slot_state``    per-slot state, records and enums, the shared slot table with its event log
* ``slot_requests`` magnetise / release / release-all requests: validation, refusals, replies
* ``balance``       hold capacity per load, load torque, vane authority used, slot suggestions
* ``adoption``      start-up adoption from the board report, a previous instance, the state file
* ``board``         the board's reported duties against the commands (confirmation, faults)
* ``state_file``    the crash-safe state file (atomic write, read with age limit, default path)
* ``torque_steps``  ESO samples, low-pass filter and settle detector of disturbance-torque steps
* ``load_estimator`` attributing torque steps to slots: attach, release confirmation, drop
* ``attachment``    slot geometry and the magnet hold model (paper Sec. IV, eq. 5 and 6)

May import: ``core.util``.
"""
