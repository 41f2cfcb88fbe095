"""Figures (:mod:`.plots`, matplotlib) and the meshcat replay (:mod:`.viewer`).

The figures' file formats are checked here, so that a run without figures need not import
matplotlib."""

#: The file formats :func:`armbound.viz.plots.encode` writes.
FORMATS = ("png", "svg", "pdf")


def check_format(fmt: str) -> str:
    """``fmt`` if it is one of :data:`FORMATS`, else :class:`ValueError` naming them."""
    if fmt not in FORMATS:
        raise ValueError(f"figure format {fmt!r}: not supported; give one of {', '.join(FORMATS)}")
    return fmt
