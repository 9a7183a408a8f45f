"""How a ROS 2 node reads a plain YAML scalar of a parameters file, and a dumper that writes
every string so that a node reads it back as a string.

rcl's parameter parser (``rcl_yaml_param_parser``, ``get_value`` in ``parse.c``) types a scalar
that is not quoted by trying, in order: a boolean word (``y``, ``yes``, ``true``, ``on``, ``n``,
``no``, ``false``, ``off`` and their capitalised forms), a C ``strtol`` integer of base 0 (so
``0x10`` is 16 and ``010`` is 8), a C ``strtod`` double (so ``nan``, ``inf``, ``Infinity``,
``0x1p3`` and ``08`` are numbers; ``1e999``, which overflows, is not), and only then a string.
PyYAML reads most of those as strings: a scenario named ``inf`` passed the command line's checks
and every node then refused its ``name`` as a DOUBLE. The C functions are called here through
ctypes, so the answer is libc's own.
"""
from __future__ import annotations

import ctypes

import yaml

BOOL_WORDS = frozenset("Y y yes Yes YES true True TRUE on On ON N n no No NO false False FALSE off Off OFF".split())
SPECIAL_DOUBLES = frozenset(f"{sign}.{word}" for sign in ("", "+", "-") for word in ("inf", "Inf", "INF")) \
    | {".nan", ".NaN", ".NAN"}

_libc = ctypes.CDLL(None, use_errno=True)
_strtol = _libc.strtol
_strtol.restype, _strtol.argtypes = ctypes.c_long, [ctypes.c_char_p, ctypes.POINTER(ctypes.c_char_p), ctypes.c_int]
_strtod = _libc.strtod
_strtod.restype, _strtod.argtypes = ctypes.c_double, [ctypes.c_char_p, ctypes.POINTER(ctypes.c_char_p)]


def _whole(parse, raw: bytes, *base) -> bool:
    """Whether the C parser ``parse`` reads all of ``raw`` without a range error (rcl's test)."""
    buffer = ctypes.create_string_buffer(raw)
    end = ctypes.c_char_p()
    ctypes.set_errno(0)
    parse(buffer, ctypes.byref(end), *base)
    if ctypes.get_errno() != 0:
        return False
    consumed = ctypes.cast(end, ctypes.c_void_p).value - ctypes.addressof(buffer)
    return 0 < consumed == len(raw)


def rcl_type(text: str) -> str:
    """'bool', 'integer', 'double' or 'string': what a ROS 2 node makes of ``text`` written as a
    plain (unquoted) YAML scalar in a parameters file."""
    if text in BOOL_WORDS:
        return "bool"
    raw = text.encode()
    if not raw or b"\0" in raw:
        return "string"
    if _whole(_strtol, raw, 0):
        return "integer"
    if text in SPECIAL_DOUBLES or _whole(_strtod, raw):
        return "double"
    return "string"


def rcl_text(text: str) -> str:
    """``text`` as the value of a ``-p NAME:=VALUE`` that a node reads as a string (rcl parses the
    value as YAML: ``--bag 2024`` gave the orchestrator an INTEGER bag_path)."""
    try:
        plain = rcl_type(text) == "string" and yaml.safe_load(f"a: {text}") == {"a": text}
    except yaml.YAMLError:
        plain = False
    return text if plain else "'" + text.replace("'", "''") + "'"


class ParametersDumper(yaml.SafeDumper):
    """yaml.SafeDumper that quotes every string a node would read as a bool or a number."""


def _represent_str(dumper, data: str):
    return dumper.represent_scalar("tag:yaml.org,2002:str", data, style="'" if rcl_type(data) != "string" else None)


ParametersDumper.add_representer(str, _represent_str)


def dump_parameters(document) -> str:
    """``document`` (a ROS 2 parameters file's mapping) as YAML text a node reads back as it is."""
    return yaml.dump(document, Dumper=ParametersDumper, sort_keys=False)
