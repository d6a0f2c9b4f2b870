"""Warp kernels of the RAPID expert-data engine, with numpy references.

Importing this package configures Warp once: module-load logging only at warning level
(set RAPID_WARP_VERBOSE=1 to see compile messages).
"""

import os as _os

import warp as _wp

if not _os.environ.get("RAPID_WARP_VERBOSE"):
    _wp.config.log_level = _wp.LOG_WARNING
