"""The layout fingerprint of the rig's messages, computed from their ctypes layout as the Rust
side computes it (FNV-1a over the type name, size, alignment and every field's name, kind and
offset), so that a Python stage and a Rust build that disagree on a layout can tell."""

import ctypes

from . import messages

_OFFSET = 0xCBF29CE484222325
_PRIME = 0x100000001B3
_MASK = (1 << 64) - 1


def _fnv(parts):
    h = _OFFSET
    for part in parts:
        for byte in part:
            h = ((h ^ byte) * _PRIME) & _MASK
        # A separator, so that ("ab", "c") and ("a", "bc") differ.
        h = ((h ^ 0xFF) * _PRIME) & _MASK
    return h


def _u64(n):
    return int(n).to_bytes(8, "little")


def fingerprint(cls):
    """The fingerprint of message, block or stage type `cls`, from its ctypes layout."""
    if hasattr(cls, "ROW"):
        return _fnv([cls.TYPE_NAME.encode(), _u64(fingerprint(cls.ROW)),
                     _u64(ctypes.sizeof(cls)), _u64(messages.BLOCK)])
    head = [cls.TYPE_NAME.encode(), _u64(ctypes.sizeof(cls)), _u64(ctypes.alignment(cls))]
    if hasattr(cls, "FIELDS_TEXT"):
        return _fnv(head + [cls.FIELDS_TEXT.encode()])
    parts = head
    for name, _ in cls._fields_:
        parts += [name.encode(), cls.KINDS[name].encode(), _u64(getattr(cls, name).offset)]
    return _fnv(parts)


def layout(cls):
    """The value of the `eha.layout` attribute of `cls`'s services."""
    return (f"{cls.TYPE_NAME} size={ctypes.sizeof(cls)} align={ctypes.alignment(cls)} "
            f"fp={fingerprint(cls):016x}")


def problems():
    """Every way in which the generated module disagrees with its own ctypes layout."""
    found = []
    for cls in messages.MESSAGES + messages.BLOCKS + messages.BY_HAND:
        n = cls.__name__
        if ctypes.sizeof(cls) != cls.SIZE:
            found.append(f"{n}: {ctypes.sizeof(cls)} bytes, Rust has {cls.SIZE}")
        if ctypes.alignment(cls) != cls.ALIGN:
            found.append(f"{n}: alignment {ctypes.alignment(cls)}, Rust has {cls.ALIGN}")
        for field, offset in getattr(cls, "OFFSETS", {}).items():
            if getattr(cls, field).offset != offset:
                found.append(f"{n}.{field}: offset {getattr(cls, field).offset}, Rust has {offset}")
        if fingerprint(cls) != cls.FINGERPRINT:
            found.append(f"{n}: fingerprint {fingerprint(cls):016x}, Rust has {cls.FINGERPRINT:016x}")
        if layout(cls) != cls.LAYOUT:
            found.append(f"{n}: layout {layout(cls)!r}, Rust has {cls.LAYOUT!r}")
    for cls in (messages.TuneRequest, messages.TuneReply):
        if ctypes.sizeof(cls) != cls.SIZE:
            found.append(f"{cls.__name__}: {ctypes.sizeof(cls)} bytes, Rust has {cls.SIZE}")
    return found


def check():
    """Raises if the module and the Rust declarations it was generated from disagree."""
    found = problems()
    if found:
        raise RuntimeError("eha_rig.messages drifted from the Rust side: " + "; ".join(found))
