"""Reading and writing CAN logs for ``vdyn replay``: any format python-can reads, fast paths for
the text formats, one clock for input and output.

Reading: :func:`read_log` yields :class:`can.Message` in file order. ``.log`` (candump -L),
``.asc`` and ``.blf`` have fast paths for their common frames (python-can's own code for the
rest; the same messages as :class:`can.LogReader`, tested); every other suffix goes through
:class:`can.LogReader` (``.csv .trc .mf4``...). The ASC and BLF fast readers subclass
python-can's readers and use their internals (``_extract_header``,
``_process_classic_can_frame``, ``_parse_data``...), so pyproject pins the python-can minor
version they are tested with; they stay because ``vdyn bench --only bus`` measures them, in
the same run, against ``can.LogReader`` on the same 5000 frames
(``log_read_speedup_vs_python_can_<fmt>``: 2.3-2.9x on a shared machine; below 1.5x a format
would go back to ``can.LogReader``). Times are as
``can.LogReader`` gives them: ASC relative to its start (python-can's default), BLF/CSV/LOG as
stored.

Writing: :func:`open_writer` picks the format from the suffix. ``.log`` and ``.asc`` have own
writers: the ``.log`` one is byte-identical to python-can's and faster; the ``.asc`` one writes
times as they are (python-can's ASCWriter shifts them to its first frame and stamps the
wall-clock date, so a replay would neither be bit-identical nor on the input's clock); ``.blf``
is python-can's with its start fixed for times that are not Unix times (:class:`BlfWriter`).
Everything else uses :class:`can.Logger`. Reading the input and the output back with
``can.LogReader`` gives the same clock.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

import can
from vdyn.gateway.codec import fast_message

from vdyn.errors import LogFormatError

READ_SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc")
WRITE_SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc", ".txt")
_CAN_ERR_FLAG = 0x20000000


class Writer(Protocol):
    def on_message_received(self, msg: can.Message) -> None: ...
    def stop(self) -> None: ...


def _suffix(path: Path) -> str:
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz" and len(suffixes) > 1:
        return suffixes[-2]
    return suffixes[-1] if suffixes else ""


# --- reading ----------------------------------------------------------------------------------

def _candump_line(line: str) -> can.Message | None:
    """One candump -L line, as python-can's CanutilsLogReader reads it (None: not a frame)."""
    parts = line.split()
    if len(parts) < 3 or not parts[0].startswith("("):
        return None
    ts, channel, frame = parts[0], parts[1], parts[2]
    timestamp = float(ts[1:-1])
    can_id_str, data = frame.split("#", 1)
    can_id = int(can_id_str, 16)
    if data[:1] == "#" or data[:1] in ("R", "r") or can_id & _CAN_ERR_FLAG:
        return None  # FD, remote, error: the general parser handles them
    msg = fast_message(timestamp, can_id & 0x1FFFFFFF, bytearray.fromhex(data),
                       len(can_id_str) > 3)
    msg.channel = int(channel) if channel.isdigit() else channel
    msg.is_rx = not (len(parts) > 3 and parts[3] == "T")
    return msg


def _read_candump(path: Path) -> Iterator[can.Message]:
    with path.open("r", encoding="ascii", errors="strict") as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                msg = _candump_line(line)
            except ValueError as err:
                raise LogFormatError(f"{path}:{lineno}: not a candump -L line: "
                                     f"{line.strip()[:60]!r}") from err
            if msg is None:  # rare frame kinds: python-can's own line parser
                msg = _general_candump(path, line, lineno)
            yield msg


def _general_candump(path: Path, line: str, lineno: int) -> can.Message:
    import io

    reader = can.CanutilsLogReader(io.StringIO(line))
    try:
        return next(iter(reader))
    except (StopIteration, ValueError) as err:
        raise LogFormatError(f"{path}:{lineno}: not a candump -L line: "
                             f"{line.strip()[:60]!r}") from err


class FastAscReader(can.ASCReader):
    """python-can's ASCReader (same header handling, relative times, same messages) with a fast
    path for the common line, a classic data frame in hex; every other line takes python-can's
    own code. About 3x faster than ``can.ASCReader`` on vdyn's logs (``vdyn bench``), tested
    equal to it."""

    def __iter__(self) -> Iterator[can.Message]:
        self._extract_header()
        fast = self._converted_base == 16
        for line in self.file:
            parts = line.split()
            if (fast and len(parts) >= 6 and parts[4] == "d" and parts[1].isdigit()
                    and parts[3] in ("Rx", "Tx")):
                msg = self._fast(parts)
                if msg is not None:
                    yield msg
                    continue
            msg = self._slow(line.strip())
            if msg is not None:
                yield msg
        self.stop()

    def _fast(self, parts: list[str]) -> can.Message | None:
        try:
            timestamp = float(parts[0]) + self.start_time
            dlc = int(parts[5], 16)
            ident = parts[2]
            extended = ident[-1:] in ("x", "X")
            frame_id = int(ident[:-1] if extended else ident, 16)
        except ValueError:
            return None
        if dlc > 8 or not parts[0][:1].isdigit() or "." not in parts[0]:
            return None
        tokens = parts[6:6 + dlc]
        hexdata = "".join(tokens)
        if len(hexdata) != 2 * len(tokens):
            return None  # odd byte spellings: python-can's parser
        try:
            data = bytearray.fromhex(hexdata)
        except ValueError:
            return None
        msg = fast_message(timestamp, frame_id, data, extended)
        msg.dlc = dlc
        msg.channel = int(parts[1]) - 1
        msg.is_rx = parts[3] == "Rx"
        return msg

    def _slow(self, line: str) -> can.Message | None:
        """One line as ``can.ASCReader.__iter__`` handles it."""
        from can.io.asc import ASC_MESSAGE_REGEX, ASC_TRIGGER_REGEX

        if trigger := ASC_TRIGGER_REGEX.match(line):
            self.start_time = (0.0 if self.relative_timestamp else
                               self._datetime_to_timestamp(trigger.group("datetime_string")))
            return None
        if not ASC_MESSAGE_REGEX.match(line):
            return None
        kwargs: dict = {}
        try:
            stamp, channel, rest = line.split(None, 2)
            kwargs["timestamp"] = float(stamp) + self.start_time
            if channel == "CANFD":
                kwargs["is_fd"] = True
            elif channel.isdigit():
                kwargs["channel"] = int(channel) - 1
            else:
                return None
        except ValueError:
            return None
        if "is_fd" not in kwargs:
            return self._process_classic_can_frame(rest, kwargs)
        return self._process_fd_can_frame(rest, kwargs)


class FastBlfReader(can.BLFReader):
    """python-can's BLFReader with a fast path for the classic CAN_MESSAGE/CAN_MESSAGE2 objects
    in a container; any other object is handed to python-can's own parser. Timestamps are
    bit-identical: ``n / 1e9`` is the correctly rounded ``n * 10**-9`` that python-can gets
    through ``Decimal`` (tested equal to ``can.BLFReader``). About 2x faster than it
    (``vdyn bench``)."""

    def _parse_data(self, data: bytes) -> Iterator[can.Message]:
        from can.io import blf

        head = blf.OBJ_HEADER_BASE_STRUCT
        unpack_head = head.unpack_from
        unpack_v1 = blf.OBJ_HEADER_V1_STRUCT.unpack_from
        unpack_msg = blf.CAN_MSG_STRUCT.unpack_from
        v1_end = head.size + blf.OBJ_HEADER_V1_STRUCT.size
        kinds = (blf.CAN_MESSAGE, blf.CAN_MESSAGE2)
        start = self.start_timestamp
        n = len(data)
        pos = 0
        while True:
            self._pos = pos
            if data[pos:pos + 4] != b"LOBJ":
                break  # padding, a partial object or a surprise: python-can decides
            if pos + head.size > n:
                return
            _, _, version, size, kind = unpack_head(data, pos)
            if pos + size > n:
                return  # continues in the next container
            if kind in kinds and version == 1:
                flags, _, _, stamp = unpack_v1(data, pos + head.size)
                channel, mflags, dlc, can_id, payload = unpack_msg(data, pos + v1_end)
                if mflags & blf.REMOTE_FLAG:
                    break
                msg = fast_message(stamp / (1e5 if flags == 1 else 1e9) + start,
                                   can_id & 0x1FFFFFFF, bytearray(payload[:dlc]),
                                   bool(can_id & blf.CAN_MSG_EXT))
                msg.dlc = dlc
                msg.channel = channel - 1
                msg.is_rx = not mflags & blf.DIR
                yield msg
                pos += size
                continue
            break
        # the rest (other objects, padding) the general way, from here
        rest = data[pos:]
        base = pos
        yield from super()._parse_data(rest)
        self._pos += base


def read_log(path: str | Path) -> Iterator[can.Message]:
    """The frames of a CAN log, in file order; :class:`LogFormatError` (naming the file) when it
    is missing, of an unknown kind, or not a CAN log python-can can read."""
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    suffix = _suffix(path)
    if suffix not in READ_SUFFIXES:
        raise LogFormatError(f"{path}: unknown log format \"{suffix}\" (python-can reads "
                             f"{', '.join(READ_SUFFIXES)})")
    if suffix == ".log" and path.suffix.lower() == ".log":
        return _checked(path, _read_candump(path))
    fast = {".asc": FastAscReader, ".blf": FastBlfReader}.get(path.suffix.lower())
    if fast is not None:
        try:
            return _checked(path, iter(fast(str(path))))
        except Exception as err:
            raise LogFormatError(f"{path}: not a CAN log python-can can read: {err}") from err
    try:
        reader = can.LogReader(str(path))
    except Exception as err:  # python-can raises many kinds for a bad file
        raise LogFormatError(f"{path}: not a CAN log python-can can read: {err}") from err
    return _checked(path, iter(reader))


def _checked(path: Path, frames: Iterator[can.Message]) -> Iterator[can.Message]:
    """Wrap reader errors into LogFormatError; a file without a single frame is not a log."""
    n = 0
    try:
        for msg in frames:
            n += 1
            yield msg
    except LogFormatError:
        raise
    except UnicodeDecodeError as err:
        raise LogFormatError(f"{path}: not a CAN log (binary data in a text format)") from err
    except Exception as err:
        raise LogFormatError(f"{path}: not a CAN log python-can can read (after {n} frames): "
                             f"{type(err).__name__}: {err}") from err
    if n == 0:
        raise LogFormatError(f"{path}: not a CAN log: no CAN frame in it")


# --- writing ----------------------------------------------------------------------------------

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


def open_writer(path: str | Path) -> Writer:
    """A writer for the format of ``path``'s suffix; LogFormatError for an unknown one."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        raise LogFormatError(f"{path}: unknown output format \"{suffix}\" (use one of "
                             f"{', '.join(WRITE_SUFFIXES)})")
    if not path.parent.is_dir():
        raise LogFormatError(f"{path}: the folder {path.parent} does not exist")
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


__all__ = ["read_log", "open_writer", "CandumpWriter", "AscWriter", "FastAscReader",
           "FastBlfReader", "BlfWriter", "READ_SUFFIXES",
           "WRITE_SUFFIXES"]
