"""The parts a report is made of: :class:`Section` (a title, text, notes) holding :class:`Image` s (PNG) and
:class:`Table` s (a DataFrame), with their HTML and Markdown forms.

``report.build`` assembles the sections and renders them; ``report.filmstrip``
makes one; both import them from here.
"""

from __future__ import annotations

import base64
import dataclasses
import io

import numpy as np
import pandas as pd


@dataclasses.dataclass
class Image:
    """A picture of the report: written as ``name`` beside report.md, embedded as a data URI in report.html."""

    name: str  # file name of the PNG
    title: str
    caption: str
    png: bytes

    @property
    def data_uri(self) -> str:
        return "data:image/png;base64," + base64.b64encode(self.png).decode()


@dataclasses.dataclass
class Table:
    """A table of the report, rendered as HTML (``html``) and Markdown (``markdown``)."""

    title: str
    frame: pd.DataFrame
    note: str = ""

    def html(self) -> str:
        return self.frame.to_html(index=False, border=0, classes="tbl", na_rep="", float_format=lambda v: f"{v:.3g}")

    def markdown(self) -> str:
        return frame_to_markdown(self.frame)


@dataclasses.dataclass
class Section:
    """One section of the report: its title and text, notes (what is missing and why), images and tables."""

    title: str
    text: str = ""
    images: list = dataclasses.field(default_factory=list)
    tables: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)


def frame_to_markdown(frame: pd.DataFrame) -> str:
    """A DataFrame as a Markdown table (pipes escaped, floats to 3 significant digits, non-finite blank)."""

    def cell(v):
        if isinstance(v, float):
            return "" if not np.isfinite(v) else f"{v:.3g}"
        return str(v).replace("|", "\\|")

    cols = [str(c).replace("|", "\\|") for c in frame.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join(" --- " for _ in cols) + "|"]
    for row in frame.itertuples(index=False):
        lines.append("| " + " | ".join(cell(v) for v in row) + " |")
    return "\n".join(lines)


def png_bytes(fig) -> bytes:
    """A matplotlib figure as PNG bytes (110 dpi); the figure is closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


__all__ = ["Image", "Section", "Table", "frame_to_markdown", "png_bytes"]
