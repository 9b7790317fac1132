"""Python stages for the eha rig.

`eha_rig.Controller`, `eha_rig.run` and `eha_rig.main` run a controller of yours as the rig's
controller process, and `eha_rig.live.Live` reads a running rig's log blocks as numpy arrays
(they need iceoryx2's Python bindings; `eha_rig.bus` builds the services as the Rust side
does). `eha_rig.messages` holds every
message of the rig as a ctypes structure, generated from the Rust declarations;
`eha_rig.layout.check()` recomputes each one's size, offsets and layout fingerprint from
Python's own ctypes layout and refuses a module that drifted from the Rust side (these two
need nothing but the standard library).
"""

from . import layout, messages

__all__ = ["Controller", "layout", "main", "messages", "run"]


def __getattr__(name):
    # The controller runtime imports iceoryx2; the layouts do not need it.
    if name in ("Controller", "main", "run"):
        from . import controller

        return getattr(controller, name)
    raise AttributeError(f"module 'eha_rig' has no attribute {name!r}")
