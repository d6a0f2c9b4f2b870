"""Newton simulation: quadrotor fleets (:mod:`.fleet`), static scene shapes, controller
tracking, the IMU log; :func:`import_newton` is how the package imports Newton."""


def import_newton():
    """``import newton``, dropping the traceback of the ImportError Newton keeps when
    ``newton_usd_schemas`` is absent (``newton._src.usd._newton_usd_schemas_import_error``,
    stored at import for a later USD call). That traceback holds every frame on the stack
    of the first import through ``f_back``: the first fleet's ``fly`` frame with all of its
    device buffers, for the life of the process, so a 1024-drone GPU run ran out of
    memory on the next fleet (80 GB H100, 2026-12-21). The exception itself stays, so
    Newton's USD error message is unchanged."""
    import newton

    try:
        from newton._src import usd as _usd
    except ImportError:  # another Newton layout: nothing kept here
        return newton
    err = getattr(_usd, "_newton_usd_schemas_import_error", None)
    if err is not None:
        err.__traceback__ = None
    return newton
