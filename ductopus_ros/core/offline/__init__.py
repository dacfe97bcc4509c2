"""Off-line analysis: the physical test-rig data model and synthetic rig sessions (``rig_data``),
parameter identification (``identify``), scenarios (``scenario``) and flight metrics
(``metrics``).

May import: every other ``core`` subpackage.
"""
