"""cvsi-can: the Characteristic Velocity Stability Indicator on a CAN bus.

Functional core (no I/O, no clock): :mod:`cvsi_can.model`, :mod:`cvsi_can.estimator`,
:mod:`cvsi_can.classifier`, :mod:`cvsi_can.core`.  Imperative shell: :mod:`cvsi_can.daemon`,
:mod:`cvsi_can.replay`, :mod:`cvsi_can.sim`, :mod:`cvsi_can.cli`.
"""

__version__ = "0.1.0"


def _warn_if_stale() -> None:
    from .compiled import stale

    old = stale()
    if old:
        import warnings

        warnings.warn(
            f"cvsi_can: the compiled {', '.join(old)} predate(s) the source: the old code runs;"
            " rebuild with `pip install -e .` (or delete cvsi_can/*.so for pure Python)",
            RuntimeWarning,
            stacklevel=2,
        )


_warn_if_stale()
