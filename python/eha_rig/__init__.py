"""Python stages for the eha rig.

`eha_rig.messages` holds every message of the rig as a ctypes structure, generated from the
Rust declarations; `eha_rig.layout.check()` recomputes each one's size, offsets and layout
fingerprint from Python's own ctypes layout and refuses a module that drifted from the Rust
side.
"""

from . import layout, messages

__all__ = ["layout", "messages"]
