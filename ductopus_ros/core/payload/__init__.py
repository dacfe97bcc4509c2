"""Payload management: slot bookkeeping and attached-load estimation (``slot_manager``, wrapped
by the slot_manager node) and the slot geometry and magnet hold model (``attachment``).

May import: ``core.util``.
"""
