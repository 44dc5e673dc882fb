"""CVSI_Status read back (cvsi_can.io.status): what the bench and the monitor see of a daemon is
what its core computed, to the frame's resolution."""

from __future__ import annotations

from cvsi_can.config import load_config
from cvsi_can.core import MonitorCore
from cvsi_can.io.status import StatusDecoder, core_status
from cvsi_can.sim import simulate_drive

SIDESLIP_RATE_LSB = 0.01  # rad/s (dbc/cvsi.dbc, SideslipRate)


def test_decoded_sideslip_rate_and_kinematic_evidence_match_the_core() -> None:
    """A break-away drive through the core: every tick's SideslipRate decodes to the core's β̇
    within half an LSB (saturated at the DBC's range), and the KinematicEvidence bit is set
    exactly on the ticks whose evidence confirms a divergence."""
    cfg = load_config()
    drive = simulate_drive(cfg, "breakaway", duration=6.0, seed=0)
    core, dec = MonitorCore(cfg), StatusDecoder(cfg)
    frames = sorted(drive.frames, key=lambda f: f.timestamp)
    i, compared, confirmed, sna = 0, 0, 0, 0
    for k in range(600):
        t = k * 0.01
        while i < len(frames) and frames[i].timestamp <= t:
            core.feed(frames[i].timestamp, frames[i].arbitration_id, frames[i].data)
            i += 1
        out, payload = core.tick(t)
        bus, own = dec.decode(payload), core_status(out, 0.0)
        assert bus is not None
        if own.sideslip_rate is None:
            assert bus.sideslip_rate is None
            sna += 1
        else:
            assert bus.sideslip_rate is not None
            want = max(-1.27, min(1.26, own.sideslip_rate))
            assert abs(bus.sideslip_rate - want) <= SIDESLIP_RATE_LSB / 2 + 1e-12, (t, bus.sideslip_rate, want)
            compared += 1
        assert bus.kinematic_evidence == own.kinematic_evidence, t
        confirmed += bus.kinematic_evidence
    assert compared > 500 and confirmed > 0 and sna < 100
