"""CDR for the lockstep hot path: the stack's messages as bytes, without rosidl Python objects,
with codecs generated once at import from the message definitions.

Why: in a lockstep sample every message is built, converted and serialized, or taken and
converted back, by rosidl's generated Python classes, which cost 5-30 us per message on
this machine against 1-3 us for ``struct``. rclpy publishes ``bytes`` as a serialized
message and takes raw subscriptions as ``bytes``, so the nodes use these functions on the
topics of every sample.

One source of truth: each codec is derived from the installed rosidl class's introspection
(``attitude_common.msg_types.layout_of_type``: the ``.msg`` file as built), never written by
hand. ``MessageCodec`` turns a layout into precompiled ``struct.Struct`` objects, one per
run of fixed-size fields and per alignment the strings before it can leave (8 at most), and
generates the Python source of the encoder and decoder (``MessageCodec.bind``; see
``MessageCodec.source``). The public functions bind API arguments to fields by name
(``stamp_ns`` to ``header.stamp`` as int ns, ``frame_id`` to ``header.frame_id``, every other
name to the field of that name): a field added to a ``.msg`` file changes the layout, is
encoded with its default (0, false, "") by the encoders that do not set it and skipped by the
decoders; a renamed or removed field that an API argument names fails at import.

The layout is plain little-endian CDR (XCDR1, encapsulation ``00 01 00 00``): primitives
aligned to their size relative to the byte after the 4-byte encapsulation header, strings
as a uint32 length that counts the terminating NUL, then the bytes and the NUL. Alignment
padding is zero (rclpy leaves it uninitialized). ``test/unit/test_cdr.py`` checks every
codec against ``rclpy.serialization`` field by field.

Decoders raise ``CdrError`` (a ``ValueError``) for bytes that are not such a message; the
nodes count those as rejected input. Stamps are integers [ns]; no rclpy import.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

from attitude_common import interfaces as itf
from attitude_common.msg_types import (
    Field,
    MessageTypeError,
    layout_from_definition,
    layout_of_type,
)

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian, no options
_NS = 1_000_000_000
_CODES = {"bool": "?", "byte": "B", "char": "B", "uint8": "B", "int8": "b", "uint16": "H",
          "int16": "h", "uint32": "I", "int32": "i", "uint64": "Q", "int64": "q",
          "float32": "f", "float64": "d"}
_DEFAULTS = {"bool": "False", "float32": "0.0", "float64": "0.0"}   # others: 0

Vec3 = tuple[float, float, float]


class CdrError(ValueError):
    """Bytes that do not hold the expected message (too short, bad string, bad header), or a
    message layout that the codec cannot handle."""


class AttitudeSample(NamedTuple):
    """A decoded ``AttitudeMRP``."""

    stamp_ns: int
    frame_id: str
    q: Vec3
    seq: int
    stale: bool = False


class TorqueSample(NamedTuple):
    """A decoded ``TorqueCommand``."""

    stamp_ns: int
    frame_id: str
    seq: int
    torque: Vec3
    saturated: bool
    held: bool


class ReferenceSampleCdr(NamedTuple):
    """A decoded ``AttitudeReference`` (q_d and its first three derivatives)."""

    stamp_ns: int
    frame_id: str
    q_d: Vec3
    q_d_dot: Vec3
    q_d_ddot: Vec3
    q_d_dddot: Vec3
    trajectory: str


class TruthSample(NamedTuple):
    """A decoded ``PlantTruth``."""

    stamp_ns: int
    frame_id: str
    seq: int
    q: Vec3
    omega: Vec3
    torque_applied: Vec3
    torque_disturbance: Vec3
    n_rejected_torque: int
    n_rejected_unmatched: int


class StateSample(NamedTuple):
    """A decoded ``ControllerState``; ``counters`` = (n_rejected_attitude,
    n_rejected_reference, n_rejected_stamp, n_stale, n_steps)."""

    stamp_ns: int
    frame_id: str
    seq: int
    e: Vec3
    e_f: Vec3
    p: Vec3
    torque: Vec3
    theta_hat: tuple[float, ...]
    counters: tuple[int, int, int, int, int]
    status: int
    status_text: str


class ClockSample(NamedTuple):
    """A decoded ``rosgraph_msgs/Clock``."""

    stamp_ns: int


# ----------------------------------------------------------------------------- generation
def _run_format(fields: Sequence[Field], start: int, lead_nul: bool,
                then_string: bool) -> tuple[str, int]:
    """struct format and size [bytes] of a run of fixed-size fields at payload offset
    ``start`` (mod 8 is what matters): the previous string's NUL first if ``lead_nul``,
    padding before each field, and the next string's uint32 length if ``then_string``."""
    pos, fmt = start, ["<"]
    if lead_nul:
        fmt.append("x")
        pos += 1
    for f in fields:
        code = _CODES[f.kind]
        size = struct.calcsize("<" + code)
        pad = -pos % size
        fmt.append("x" * pad + (f"{f.count}{code}" if f.count > 1 else code))
        pos += pad + size * f.count
    if then_string:
        pad = -pos % 4
        fmt.append("x" * pad + "I")
        pos += pad + 4
    return "".join(fmt), pos - start


class _Binding(NamedTuple):
    """API argument ``name`` bound to ``fields`` (in layout order); ``how``: "ns" (a
    builtin_interfaces/Time as int ns), "one" (a scalar or string), "seq" (a sequence)."""

    name: str
    fields: tuple[Field, ...]
    how: str


class MessageCodec:
    """Encoders and decoders of one message type from its flat layout (``msg_types.Field``).

    ``encode(values)`` / ``decode(data)`` take and give one value per field of ``fields``
    (a fixed array as a sequence; strings as UTF-8 bytes in, str out); ``bind`` generates
    the named functions the nodes use. Raises CdrError for layouts with variable arrays.
    """

    def __init__(self, ros_type: str, layout: Sequence[Field]) -> None:
        self.ros_type = ros_type
        self.fields: tuple[Field, ...] = tuple(layout)
        self.source: dict[str, str] = {}
        self._segments: list[tuple[list[Field], Field | None]] = []
        fixed: list[Field] = []
        for f in self.fields:
            if f.kind == "string":
                self._segments.append((fixed, f))
                fixed = []
            elif f.kind in _CODES:
                fixed.append(f)
            else:
                raise CdrError(f"{ros_type}: the codec does not handle {f.kind} ({f.path})")
        self._segments.append((fixed, None))
        names = [f"f{i}" for i in range(len(self.fields))]
        enc, dec = self._generate(
            [_Binding(n, (f,), "one") for n, f in zip(names, self.fields, strict=True)],
            "encode_fields", "decode_fields", None, {})
        self._encode, self.decode = enc, dec

    def encode(self, values: Sequence[Any]) -> bytes:
        """CDR bytes of one value per field (in ``fields`` order)."""
        return self._encode(*values)

    def bind(self, sample: type, noun: str,
             paths: Mapping[str, str | tuple[str, ...]] | None = None,
             ) -> tuple[Callable[..., bytes], Callable[[bytes], Any]]:
        """(``encode_<noun>``, ``decode_<noun>``) whose arguments, and whose result's fields,
        are those of the NamedTuple ``sample``, each bound to the field ``paths`` names
        (default: ``stamp_ns`` -> ``header.stamp``, ``frame_id`` -> ``header.frame_id``,
        any other name -> the field of that name). A tuple of paths binds one sequence
        argument to several fields. Names ending in ``_ns`` bind a Time as int ns."""
        defaults = {"stamp_ns": "header.stamp", "frame_id": "header.frame_id"}
        bindings = []
        for name in sample._fields:  # type: ignore[attr-defined]  # a NamedTuple class
            spec = (paths or {}).get(name, defaults.get(name, name))
            chosen = tuple(f for p in ((spec,) if isinstance(spec, str) else spec)
                           for f in self._under(p))
            if name.endswith("_ns"):
                if [(f.path.rsplit(".", 1)[-1], f.kind) for f in chosen] != [
                        ("sec", "int32"), ("nanosec", "uint32")]:
                    raise CdrError(f"{self.ros_type}: {spec} is not a builtin_interfaces/Time")
                how = "ns"
            elif len(chosen) == 1 and chosen[0].count == 1 and isinstance(spec, str) \
                    and chosen[0].path == spec:
                how = "one"
            else:
                if any(f.kind == "string" for f in chosen):
                    raise CdrError(f"{self.ros_type}: a string inside sequence {name}")
                how = "seq"
            bindings.append(_Binding(name, chosen, how))
        used = [f.path for b in bindings for f in b.fields]
        if len(used) != len(set(used)):
            raise CdrError(f"{self.ros_type}: a field is bound twice in {sample.__name__}")
        return self._generate(bindings, f"encode_{noun}", f"decode_{noun}", sample,
                              dict(getattr(sample, "_field_defaults", {})))

    def _under(self, path: str) -> list[Field]:
        out = [f for f in self.fields
               if f.path == path or f.path.startswith((path + ".", path + "["))]
        if not out:
            raise CdrError(f"{self.ros_type} has no field {path!r}")
        return out

    # ------------------------------------------------------------------------- the code
    def _generate(self, bindings: list[_Binding], enc_name: str, dec_name: str,
                  sample: type | None, defaults: dict[str, Any],
                  ) -> tuple[Callable[..., bytes], Callable[[bytes], Any]]:
        """Compile the encoder and decoder of ``bindings`` (source kept in ``source``)."""
        ns: dict[str, Any] = {"_struct_error": struct.error, "_Err": CdrError,
                              "_ENC": ENCAPSULATION, "_new": tuple.__new__, "_Cls": sample,
                              "_defaults": defaults}
        pre, value_of = _encoder_values(bindings)
        var = {f.path: f"_v{i}" for i, f in enumerate(self.fields)}
        enc, pieces, dec = self._segment_code(ns, value_of, var)
        checks, results = _decoder_results(bindings, var)
        tail = "".join(r + ", " for r in results)
        dec += [*checks, f"    return ({tail})" if sample is None
                else f"    return _new(_Cls, ({tail}))"]
        params = ", ".join(f"{b.name}=_defaults[{b.name!r}]" if b.name in defaults
                           else b.name for b in bindings)
        enc = [*pre, *enc, f"    return {pieces[0]}" if len(pieces) == 1 else
               f"    return b''.join(({', '.join(pieces)}))"]
        src = (f"def {enc_name}({params}):\n" + "\n".join(enc) + "\n\n\n"
               f"def {dec_name}(data):\n" + "\n".join(dec) + "\n")
        exec(compile(src, f"<cdr {self.ros_type}>", "exec"), ns)
        self.source[enc_name] = src
        encoder, decoder = ns[enc_name], ns[dec_name]
        encoder.__doc__ = f"``{self.ros_type}`` as CDR bytes (strings as UTF-8 bytes)."
        decoder.__doc__ = f"``{self.ros_type}`` from CDR bytes; CdrError if they are not one."
        if sample is not None:
            ann = {k: getattr(v, "__forward_arg__", v)
                   for k, v in getattr(sample, "__annotations__", {}).items()}
            encoder.__annotations__ = {b.name: "bytes" if ann.get(b.name) in ("str", str)
                                       else ann.get(b.name, "Any") for b in bindings}
            encoder.__annotations__["return"] = "bytes"
            decoder.__annotations__ = {"data": "bytes", "return": sample.__name__}
        return encoder, decoder

    def _segment_code(self, ns: dict[str, Any], value_of: dict[str, str],
                      var: dict[str, str]) -> tuple[list[str], list[str], list[str]]:
        """(encoder lines, the encoder's pieces to join, decoder lines) of every run of
        fixed fields and the string after it; puts their structs into ``ns``."""
        def enc_value(f: Field) -> str:
            if f.path in value_of:
                return value_of[f.path]
            if f.kind == "string":
                return 'b""'
            return ", ".join([_DEFAULTS.get(f.kind, "0")] * f.count)

        enc: list[str] = []
        dec = ["    if len(data) < MIN or data[:2] != b'\\x00\\x01':",
               "        raise _Err('not a little-endian CDR message')", "    try:"]
        pieces: list[str] = []
        for i, (fixed, string) in enumerate(self._segments):
            last = string is None
            if i == 0:
                fmt, size = _run_format(fixed, 0, False, not last)
                ns[f"_E{i}"] = struct.Struct("<4s" + fmt[1:])
                ns[f"_D{i}"] = struct.Struct(fmt)
                ns["MIN"] = 4 + size
                e_index, d_at = "", "4"
                next_pos = str(size)      # payload offset of the string's bytes
            else:
                if not fixed and last:    # only the previous string's NUL
                    pieces.append('b"\\0"')
                    break
                enc_fmts = [_run_format(fixed, m, True, not last) for m in range(8)]
                dec_fmts = [_run_format(fixed, m, False, not last) for m in range(8)]
                ns[f"_E{i}"] = [struct.Struct(f) for f, _ in enc_fmts]
                ns[f"_Z{i}"] = [z for _, z in enc_fmts]
                ns[f"_D{i}"] = [struct.Struct(f) for f, _ in dec_fmts]
                ns[f"_DZ{i}"] = [z for _, z in dec_fmts]
                enc.append(f"    _m{i} = _p{i} & 7")
                dec.append(f"        _m{i} = (_e{i - 1} - 4) & 7")
                e_index, d_at = f"[_m{i}]", f"_e{i - 1}"
                next_pos = f"_p{i} + _Z{i}[_m{i}]"
            args = [enc_value(f) for f in fixed]
            targets = _targets(fixed, var)
            if string is not None:
                enc.append(f"    _n{i} = len({enc_value(string)})")
                args.append(f"_n{i} + 1")
                targets.append(f"_n{i}")
            pieces.append(f"_E{i}{e_index}.pack({', '.join((['_ENC'] if i == 0 else []) + args)})")
            if targets:
                dec.append(f"        {', '.join(targets)}, = _D{i}{e_index}.unpack_from("
                           f"data, {d_at})")
            if string is None:
                break
            pieces.append(enc_value(string))
            after, after_string = self._segments[i + 1]
            if after or after_string is not None:   # payload offset of the string's NUL
                enc.append(f"    _p{i + 1} = {next_pos} + _n{i}")
            dec += _string_lines(i, string.path, var[string.path],
                                 "MIN" if i == 0 else f"_e{i - 1} + _DZ{i}[_m{i}]")
        dec += ["    except _struct_error:",
                "        raise _Err(f'message too short: {len(data)} bytes') from None"]
        return enc, pieces, dec


def _encoder_values(bindings: list[_Binding]) -> tuple[list[str], dict[str, str]]:
    """(lines splitting stamps into sec/nanosec, {field path: its value's expression})."""
    value_of: dict[str, str] = {}
    pre: list[str] = []
    for b in bindings:
        if b.how == "ns":
            pre.append(f"    {b.name}_s, {b.name}_n = divmod({b.name}, {_NS})")
            value_of[b.fields[0].path] = f"{b.name}_s"
            value_of[b.fields[1].path] = f"{b.name}_n"
        elif b.how == "one":
            value_of[b.fields[0].path] = b.name if b.fields[0].count == 1 else f"*{b.name}"
        else:
            i = 0
            for f in b.fields:
                value_of[f.path] = ", ".join(f"{b.name}[{i + k}]" for k in range(f.count))
                i += f.count
    return pre, value_of


def _targets(fields: Sequence[Field], var: dict[str, str]) -> list[str]:
    """The decoder's variable names of ``fields``' values (one per array element)."""
    return [f"{var[f.path]}_{k}" if f.count > 1 else var[f.path]
            for f in fields for k in range(f.count)]


def _string_lines(i: int, path: str, target: str, start: str) -> list[str]:
    """Decoder lines reading string ``i`` (length ``_n<i>``, NUL included) at ``start``."""
    return [f"        _s{i} = {start}",
            f"        _e{i} = _s{i} + _n{i}",
            f"        if _n{i} < 1 or _e{i} > len(data) or data[_e{i} - 1]:",
            f"            raise _Err('bad {path} string')",
            "        try:",
            f"            {target} = data[_s{i}:_e{i} - 1].decode()",
            "        except UnicodeDecodeError:",
            f"            raise _Err('{path} is not UTF-8') from None"]


def _decoder_results(bindings: list[_Binding], var: dict[str, str],
                     ) -> tuple[list[str], list[str]]:
    """(decoder lines checking stamps, the result's expressions, one per binding)."""
    checks, results = [], []
    for b in bindings:
        if b.how == "ns":
            s, n = var[b.fields[0].path], var[b.fields[1].path]
            checks += [f"    if {n} >= {_NS}:",
                       f"        raise _Err(f'stamp nanosec {{{n}}} out of range')"]
            results.append(f"{s} * {_NS} + {n}")
        elif b.how == "one" and b.fields[0].count == 1:
            results.append(var[b.fields[0].path])
        else:
            results.append("(" + "".join(f"{t}, " for t in _targets(b.fields, var)) + ")")
    return checks, results


def codec_of(ros_type: str) -> MessageCodec:
    """The codec of an installed type, from its rosidl introspection (cached)."""
    if ros_type not in _CODECS:
        try:
            _CODECS[ros_type] = MessageCodec(ros_type, layout_of_type(ros_type))
        except MessageTypeError as exc:
            raise CdrError(str(exc)) from None
    return _CODECS[ros_type]


def codec_from_definition(ros_type: str, text: str) -> MessageCodec:
    """The codec of ``ros_type`` from a ros2msg definition text (e.g. a bag's schema)."""
    try:
        return MessageCodec(ros_type, layout_from_definition(ros_type, text))
    except MessageTypeError as exc:
        raise CdrError(str(exc)) from None


_CODECS: dict[str, MessageCodec] = {}

# ----------------------------------------------------------------------------- the stack's
encode_clock, decode_clock = codec_of(itf.CLOCK.type).bind(ClockSample, "clock",
                                                          {"stamp_ns": "clock"})
encode_attitude, decode_attitude = codec_of(itf.ATTITUDE.type).bind(AttitudeSample, "attitude")
encode_torque, decode_torque = codec_of(itf.TORQUE.type).bind(TorqueSample, "torque")
encode_reference, decode_reference = codec_of(itf.REFERENCE.type).bind(
    ReferenceSampleCdr, "reference")
encode_truth, decode_truth = codec_of(itf.PLANT_TRUTH.type).bind(TruthSample, "truth")
encode_state, decode_state = codec_of(itf.CONTROLLER_STATE.type).bind(
    StateSample, "state", {"counters": ("n_rejected_attitude", "n_rejected_reference",
                                        "n_rejected_stamp", "n_stale", "n_steps")})
