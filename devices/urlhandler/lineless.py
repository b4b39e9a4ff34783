"""A pyserial port base for links that have no modem or handshake lines (USB bulk, the virtual unit)."""

from __future__ import annotations

from serial.serialutil import SerialBase


class LinelessSerial(SerialBase):
    """No break condition and no RTS/DTR to set; CTS, DSR and CD read as asserted, RI as not, so
    pyserial's callers see a link that is always ready."""

    def _update_break_state(self) -> None:
        """No break line."""

    def _update_rts_state(self) -> None:
        """No handshake lines."""

    def _update_dtr_state(self) -> None:
        """No handshake lines."""

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
