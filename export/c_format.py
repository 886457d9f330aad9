"""Printing numbers and arrays as C99 source, exactly.

Every float32 is printed so that a C compiler reads back the very same bits: as a hexadecimal
float literal (`0x1.8p+1f`, exact by construction) or, with `fmt="dec"`, as `%.9g` (nine
significant digits round-trip any float32). Non-finite values are refused: a parameter that is
NaN or inf is a training bug to stop on, not something to ship to a drone.
"""

from __future__ import annotations

import numpy as np

FORMATS = ("hex", "dec")


def c_float(x, fmt: str = "hex") -> str:
    """One float32 as a C literal with the `f` suffix."""
    v = np.float32(x)
    if not np.isfinite(v):
        raise ValueError(f"refusing to print a non-finite float ({v}) into a C header")
    if fmt == "hex":
        h = float(v).hex()  # float32 -> float64 is exact, so is its hex form
        mant, exp = h.split("p")
        mant = mant.rstrip("0").rstrip(".") if "." in mant else mant
        return f"{mant}p{exp}f"
    if fmt == "dec":
        s = f"{float(v):.9g}"
        return (s if any(c in s for c in ".en") else s + ".0") + "f"
    raise ValueError(f"unknown float format {fmt!r}; expected one of {FORMATS}")


def _nested(a: np.ndarray, fmt: str, indent: int, per_line: int) -> str:
    pad = " " * indent
    if a.ndim == 1:
        items = [c_float(x, fmt) if a.dtype.kind == "f" else str(int(x)) for x in a]
        lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
        if len(lines) <= 1:
            return "{" + (lines[0] if lines else "") + "}"
        return "{\n" + ",\n".join(pad + "  " + ln for ln in lines) + "\n" + pad + "}"
    inner = [_nested(x, fmt, indent + 2, per_line) for x in a]
    return "{\n" + ",\n".join(pad + "  " + s for s in inner) + "\n" + pad + "}"


def c_array(name: str, a, ctype: str = "float", fmt: str = "hex", comment: str = "",
            per_line: int = 4, attribute: str = "") -> str:
    """`static const <ctype> NAME[d0][d1]... = {...};` with the array's own shape (and
    `attribute`, a macro such as an alignment, after it). A 0-d array becomes a one-element
    array."""
    a = np.asarray(a)
    if ctype == "float":
        a = a.astype(np.float32)
    a = a.reshape(1) if a.ndim == 0 else a
    dims = "".join(f"[{d}]" for d in a.shape)
    head = f"/* {comment} */\n" if comment else ""
    attr = f" {attribute}" if attribute else ""
    return f"{head}static const {ctype} {name}{dims}{attr} = {_nested(a, fmt, 0, per_line)};\n"


def c_define(name: str, value, fmt: str = "hex", comment: str = "") -> str:
    """`#define NAME value` for ints, floats (exact, as above) and strings."""
    if isinstance(value, (bool, np.bool_)):
        text = str(int(value))
    elif isinstance(value, (int, np.integer)):
        text = str(int(value))
    elif isinstance(value, (float, np.floating)):
        text = f"({c_float(value, fmt)})"
    elif isinstance(value, str):
        if any(c in value for c in '"\\\n'):
            raise ValueError(f"string macro {name} holds a character C would need escaped")
        text = f'"{value}"'
    else:
        raise TypeError(f"{name}: cannot print a {type(value).__name__} as a C macro")
    tail = f"  /* {comment} */" if comment else ""
    return f"#define {name} {text}{tail}\n"


def c_header(guard: str, body: str, preamble: str) -> str:
    """Wrap `body` in an include guard under a comment block `preamble`."""
    lines = "\n".join((" * " + ln).rstrip() for ln in preamble.strip().splitlines())
    return (f"/*\n{lines}\n */\n#ifndef {guard}\n#define {guard}\n\n{body}\n"
            f"#endif /* {guard} */\n")
