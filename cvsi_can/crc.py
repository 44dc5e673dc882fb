"""CRC-8/SAE-J1850 end-to-end protection, as docs/method.md §7 fixes it for every cvsi-can frame.

poly 0x1D, init 0xFF, xorout 0xFF, no reflection; check value of ``b"123456789"`` is 0x4B.
The protected data are the 16-bit data ID (low byte, then high byte) followed by
payload bytes 1..7; the CRC itself sits in byte 0.
"""

from __future__ import annotations

__all__ = ["TABLE", "crc8_sae_j1850", "e2e_crc"]


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


TABLE = _make_table()


def crc8_sae_j1850(data: bytes | bytearray | memoryview) -> int:
    """CRC-8/SAE-J1850 of ``data``."""
    crc = 0xFF
    for byte in bytes(data):
        crc = TABLE[crc ^ byte]
    return crc ^ 0xFF


def e2e_crc(data_id: int, payload: bytes | bytearray | memoryview) -> int:
    """CRC of a protected frame: data ID (low, high) then ``payload[1:8]``.

    ``payload`` is the whole frame (byte 0 is the CRC slot and is ignored).
    """
    body = bytes(payload)
    return crc8_sae_j1850(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)) + body[1:8])
