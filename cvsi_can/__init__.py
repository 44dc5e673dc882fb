"""cvsi-can: the Characteristic Velocity Stability Indicator on a CAN bus.

Functional core (no I/O, no clock): :mod:`cvsi_can.model`, :mod:`cvsi_can.estimator`,
:mod:`cvsi_can.classifier`, :mod:`cvsi_can.core`.  Imperative shell: :mod:`cvsi_can.daemon`,
:mod:`cvsi_can.replay`, :mod:`cvsi_can.sim`, :mod:`cvsi_can.cli`.
"""

__version__ = "0.1.0"
