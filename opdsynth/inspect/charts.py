"""Charts (plots of numbers, not pictures of data) drawn with matplotlib, one look for all of them.

`with figure(width_px, height_px) as fig:` gives a `Figure` on the Agg canvas (no pyplot, no display, no
global state) with the house look applied while it is drawn and saved; `save_figure(fig, path)` writes it
as PNG, SVG or PDF by the path's suffix, undated, so the same data gives the same file. `line_chart` draws
{name: [(x, y)]} series into an axes. matplotlib is imported inside the functions, so `import opdsynth`
stays light.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FORMATS = (".png", ".svg", ".pdf")
# Part colours everywhere in opdsynth's pictures and charts. Kept apart from the green/orange/red of axis accuracy.
LABEL_COLOURS = {"drawer": (40, 110, 250), "door": (185, 60, 225), "lid": (0, 185, 185)}
DPI = 100
# The house look (matplotlib reads rcParams when an element is made, hence `figure` as a context).
STYLE = {
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "legend.frameon": False,
    "svg.hashsalt": "opdsynth",  # stable element ids in SVG output
    "svg.fonttype": "none",  # text stays text in SVG
}
_UNDATED = {".png": {}, ".svg": {"Date": None}, ".pdf": {"CreationDate": None}}


def rgb(colour: Sequence[int]) -> tuple[float, float, float]:
    """A 0-255 RGB triple (the PIL pictures' colours) as matplotlib's 0-1 floats."""
    r, g, b = colour[:3]
    return r / 255.0, g / 255.0, b / 255.0


@contextmanager
def figure(width_px: int, height_px: int) -> Iterator[Figure]:
    """A figure of exactly width_px x height_px (as PNG) on the Agg canvas, in the house look: draw and
    save it inside the `with` block, where the look applies."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI, layout="constrained")
        FigureCanvasAgg(fig)
        yield fig


def save_figure(fig: Figure, path: Path) -> Path:
    """Write `fig` to `path` as .png, .svg or .pdf (by its suffix); a ValueError names other suffixes."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"chart {path}: unknown format {path.suffix!r}; valid: {', '.join(FORMATS)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, format=suffix[1:], metadata=_UNDATED[suffix])
    return path


def line_chart(
    ax: Axes,
    series: Mapping[str, Sequence[tuple[float, float]]],
    title: str,
    xlabel: str,
    ylabel: str,
    colours: Mapping[str, Sequence[int]] | None = None,
    markers_below: int = 30,
) -> None:
    """Lines of {name: [(x, y)]} with a legend; series shorter than `markers_below` points get markers.
    Without any point the axes says 'no data'."""
    colours = colours or {}
    ax.set_title(title, loc="left")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    drawn = False
    for name, points in series.items():
        if not points:
            continue
        xs, ys = zip(*points, strict=True)
        colour = rgb(colours[name]) if name in colours else None
        marker = "o" if len(points) < markers_below else None
        ax.plot(xs, ys, label=name, color=colour, marker=marker, markersize=4, linewidth=1.8)
        drawn = True
    if drawn:
        ax.legend(loc="best")
    else:
        ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center", color="0.4")
