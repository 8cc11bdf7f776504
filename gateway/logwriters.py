"""Writing CAN logs for ``vdyn replay`` (re-exported by :mod:`vdyn.gateway.logio`, whose
docstring describes the formats): :func:`open_writer` picks the format from the suffix;
``.log`` and ``.asc`` have own writers, ``.blf`` is python-can's with its start fixed for times
that are not Unix times, everything else :class:`can.Logger`. Reading the input and the output
back with ``can.LogReader`` gives the same clock.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import can

from vdyn.errors import LogFormatError

WRITE_SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc", ".txt")


class Writer(Protocol):
    def on_message_received(self, msg: can.Message) -> None: ...
    def stop(self) -> None: ...


class CandumpWriter:
    """candump -L text, byte-identical to python-can's CanutilsLogWriter for data frames."""

    def __init__(self, path: Path, channel: str = "vcan0") -> None:
        self.file = path.open("w", encoding="ascii", newline="\n")
        self.channel = channel
        self.last = None
        self._buf: list[str] = []

    def on_message_received(self, msg: can.Message) -> None:
        if self.last is None:
            self.last = msg.timestamp or 0.0
        t = msg.timestamp if msg.timestamp >= self.last else self.last
        if (msg.is_error_frame or msg.is_remote_frame or msg.is_fd
                or not isinstance(msg.channel, str | None)):
            self._flush()
            w = can.CanutilsLogWriter(self.file, channel=self.channel)
            w.last_timestamp = self.last
            w.on_message_received(msg)
            return
        channel = msg.channel if msg.channel is not None else self.channel
        if channel.isdigit():
            channel = f"can{channel}"
        ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
        self._buf.append(f"({t:f}) {channel} {ident}#{msg.data.hex().upper()}"
                         f"{' R' if msg.is_rx else ' T'}\n")
        if len(self._buf) >= 4096:
            self._flush()

    def _flush(self) -> None:
        self.file.write("".join(self._buf))
        self._buf.clear()

    def stop(self) -> None:
        self._flush()
        self.file.close()


class AscWriter:
    """Vector ASC text with the frames' own times (``timestamps absolute``) and a fixed date, so
    ``can.LogReader`` reads back the clock that was written and two runs are bit-identical."""

    DATE = "Thu Jan 1 00:00:00.000 1970"

    def __init__(self, path: Path) -> None:
        self.file = path.open("w", encoding="ascii", newline="\n")
        self.file.write(f"date {self.DATE}\nbase hex  timestamps absolute\n"
                        f"internal events logged\n// version 9.0.0\n"
                        f"Begin Triggerblock {self.DATE}\n{0.0: 9.6f} Start of measurement\n")
        self._buf: list[str] = []

    def on_message_received(self, msg: can.Message) -> None:
        ch = (msg.channel + 1) if isinstance(msg.channel, int) else 1
        if msg.is_error_frame:
            line = f"{ch}  ErrorFrame"
        else:
            ident = f"{msg.arbitration_id:X}" + ("x" if msg.is_extended_id else "")
            kind = (f"r {msg.dlc:x}" if msg.is_remote_frame
                    else f"d {msg.dlc:x} {msg.data.hex(' ').upper()}")
            line = f"{ch}  {ident:<15} {'Rx' if msg.is_rx else 'Tx':<4} {kind}"
        self._buf.append(f"{msg.timestamp: 9.6f} {line}\n")
        if len(self._buf) >= 4096:
            self.file.write("".join(self._buf))
            self._buf.clear()

    def stop(self) -> None:
        self.file.write("".join(self._buf))
        self.file.write("End TriggerBlock\n")
        self.file.close()


class BlfWriter(can.BLFWriter):
    """python-can's BLFWriter, on the frames' own clock also for times that are not Unix times
    (logs starting near 0): python-can stores such a start as "no date" (read back as 0) but
    takes the offsets from the first frame, so ``can.LogReader`` would shift every time by it."""

    def _add_object(self, obj_type: int, data: bytes, timestamp: float | None = None) -> None:
        if self.start_timestamp is None and timestamp is not None and timestamp < 631152000:
            self.start_timestamp = 0.0  # what the reader assumes for a start without a date
        super()._add_object(obj_type, data, timestamp)


def check_output(path: str | Path) -> None:
    """LogFormatError (naming ``path``) for an output of an unknown format or in no folder."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        raise LogFormatError(f"{path}: unknown output format \"{suffix}\" (use one of "
                             f"{', '.join(WRITE_SUFFIXES)})")
    if not path.parent.is_dir():
        raise LogFormatError(f"{path}: the folder {path.parent} does not exist")
    if path.is_dir():
        raise LogFormatError(f"{path}: is a folder, not a file to write")


def open_writer(path: str | Path) -> Writer:
    """A writer for the format of ``path``'s suffix; LogFormatError for an unknown one."""
    path = Path(path)
    check_output(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".log":
            return CandumpWriter(path)
        if suffix == ".asc":
            return AscWriter(path)
        if suffix == ".blf":
            return BlfWriter(str(path))
        return can.Logger(str(path))
    except OSError as err:
        raise LogFormatError(f"{path}: cannot write: {err.strerror}") from err
    except Exception as err:  # e.g. .mf4 without asammdf
        raise LogFormatError(f"{path}: cannot write this format: {err}") from err


__all__ = ["open_writer", "check_output", "CandumpWriter", "AscWriter", "BlfWriter",
           "Writer", "WRITE_SUFFIXES"]
