"""The 3D view of the testbed (viser), in its own process, reading the control process's segment.

Public surface: run it with `python -m backend.viewer` (main) or run_viewer(); the pure
geometry (sample and state → poses and colours) is re-exported for tests and reuse.
Importing the package imports nothing else (not viser, not numpy: the CLI takes the viewer's
options from `_args` while it parses): every name loads on first use.
"""

import lazy_loader

# The names and where they come from are the stub's (__init__.pyi, which type checkers read).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
