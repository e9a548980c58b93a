"""``write_report``: one self-contained folder (index.html + assets/) per run.

The page shows the tables, then one section per clip with its videos side by side (e.g. ground
truth | prediction | contact-flow overlay, embedded with ``<video>`` and relative paths), and a
per-frame plot (inline SVG) of the clip's metrics. No external CDN, no JavaScript library: the
folder can be zipped, mailed or served as is.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass, field
from html import escape
from pathlib import Path

import numpy as np

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.report.media import write_mp4, write_png
from contactflow.report.svg import LinePlot, svg_line_plot


@dataclass
class ClipEntry:
    """One clip of the report.

    Attributes:
        name: the clip's name (section heading).
        videos: label -> an mp4 file (copied into the report) or (T, H, W, 3) uint8 frames (encoded),
            shown left to right in insertion order, e.g. ``{"ground truth": ..., "prediction": ...,
            "contact flow": ...}``.
        per_frame: metric -> per-frame values; PSNR (and any other given) is plotted per frame.
        caption: a line under the heading (e.g. the clip's mean scores).
        fps: frame rate used when encoding frame arrays.
    """

    name: str
    videos: dict[str, Path | str | np.ndarray] = field(default_factory=dict)
    per_frame: dict[str, list[float]] = field(default_factory=dict)
    caption: str = ""
    fps: float = 8.0


@dataclass
class SimpleTable:
    """A generic table for the report: a header and rows of already formatted cells."""

    title: str
    header: list[str]
    rows: list[list[str]]
    note: str = ""


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px;color:#222;max-width:1400px}
h1{font-size:22px} h2{font-size:18px;margin-top:28px;border-bottom:1px solid #ddd;padding-bottom:4px}
table{border-collapse:collapse;margin:8px 0 4px 0;font-size:13px}
th,td{border:1px solid #ccc;padding:4px 8px;text-align:right} th{background:#f0f0f0}
td.l,th.l{text-align:left} p.note{font-size:12px;color:#555;margin:2px 0 12px 0}
.videos{display:flex;gap:12px;flex-wrap:wrap;align-items:flex-start}
figure{margin:0} figcaption{font-size:12px;text-align:center;color:#444}
video{width:256px;max-width:100%;background:#000;display:block;image-rendering:pixelated}
button{margin:6px 0;font-size:12px} .caption{font-size:13px;color:#333}
"""

_JS = """
function playClip(id){document.querySelectorAll('#'+id+' video').forEach(function(v){v.currentTime=0;v.play();});}
"""


def _slug(text: str) -> str:
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_")
    return slug or "item"


def _render_table(table) -> str:
    if isinstance(table, SimpleTable):
        head = "".join(f'<th class="{"l" if i == 0 else ""}">{escape(h)}</th>' for i, h in enumerate(table.header))
        body = "".join("<tr>" + "".join(f'<td class="{"l" if i == 0 else ""}">{escape(str(c))}</td>'
                                        for i, c in enumerate(row)) + "</tr>" for row in table.rows)
        title, note = table.title, table.note
    elif hasattr(table, "columns") and hasattr(table, "cell"):  # contactflow.metrics.table.Table
        head = ('<th class="l">Approach</th><th class="l">Action Encoding</th><th class="l">Backbone</th>'
                + "".join(f"<th>{escape(c.header)} {c.arrow}</th>" for c in table.columns))
        rows = []
        for r in table.rows:
            cells = []
            for c in table.columns:
                text = escape(table.cell(r, c, bold_best=False))
                if r.values.get(c.key) is not None and table.best(c) == r.values.get(c.key):
                    text = f"<b>{text}</b>"
                cells.append(f"<td>{text}</td>")
            rows.append(f'<tr><td class="l">{escape(r.approach)}</td><td class="l">{escape(r.action_encoding or "–")}'
                        f'</td><td class="l">{escape(r.backbone)}</td>{"".join(cells)}</tr>')
        body = "".join(rows)
        title, note = table.title, table.note
    else:
        raise ValidationError("tables", "metrics.table.Table or report.SimpleTable entries", type(table).__name__)
    out = f"<h3>{escape(title)}</h3><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
    if note:
        out += f'<p class="note">{escape(note)}</p>'
    return out


def _place_video(src, assets: Path, clip_slug: str, label: str, fps: float) -> tuple[str, str | None]:
    """Put one video into assets/; returns (relative video path, relative poster path or None).

    The poster is the clip's last frame: every rollout starts from the same first frame, so a frame-0
    poster would show identical pictures until played."""
    stem = f"{clip_slug}__{_slug(label)}"
    if isinstance(src, np.ndarray):
        frames = np.asarray(src)
        write_mp4(assets / f"{stem}.mp4", frames, fps)
        write_png(assets / f"{stem}.png", frames[-1])  # the last frame: where rollouts differ most
        return f"assets/{stem}.mp4", f"assets/{stem}.png"
    path = Path(src)
    if not path.is_file():
        raise FileFormatError(path, f"video for clip '{clip_slug}' ({label}) not found")
    dest = assets / f"{stem}{path.suffix.lower()}"
    if path.resolve() != dest.resolve():
        shutil.copyfile(path, dest)
    return f"assets/{dest.name}", None


def write_report(
    out_dir: str | Path,
    title: str,
    tables: list = (),
    clips: list[ClipEntry] = (),
    plots: list[LinePlot] = (),
    notes: list[str] = (),
    plot_metrics: tuple[str, ...] = ("psnr",),
    sections: list[str] = (),
) -> Path:
    """Write ``out_dir/index.html`` and ``out_dir/assets/``.

    Args:
        out_dir: the report folder (created).
        title: page title.
        tables: :class:`contactflow.metrics.table.Table` or :class:`SimpleTable` objects, shown first.
        clips: one section per clip with its videos side by side and its per-frame plot.
        plots: extra plots shown after the tables.
        notes: paragraphs shown under the title (protocol, skipped metrics, ...).
        sections: ready HTML fragments appended after the clips (built and escaped by their
            writer, e.g. ``verify.report.verify_section_html``; their images in ``assets/``).
        plot_metrics: which of a clip's ``per_frame`` metrics get a per-frame plot (one plot each).

    Returns:
        The path of index.html.
    """
    out_dir = Path(out_dir)
    assets = out_dir / "assets"
    assets.mkdir(parents=True, exist_ok=True)
    body = [f"<h1>{escape(title)}</h1>"]
    body += [f'<p class="note">{escape(n)}</p>' for n in notes]
    if tables:
        body.append("<h2>Results</h2>")
        body += [_render_table(t) for t in tables]
    for plot in plots:
        body.append(svg_line_plot(plot))
    seen: set[str] = set()
    for clip in clips:
        slug = _slug(clip.name)
        while slug in seen:
            slug += "_"
        seen.add(slug)
        section = [f'<section id="clip-{slug}"><h2>{escape(clip.name)}</h2>']
        if clip.caption:
            section.append(f'<p class="caption">{escape(clip.caption)}</p>')
        if clip.videos:
            section.append(f'<button onclick="playClip(\'clip-{slug}\')">play side by side</button>'
                           '<div class="videos">')
            for label, src in clip.videos.items():
                rel, poster = _place_video(src, assets, slug, label, clip.fps)
                poster_attr = f' poster="{escape(poster)}"' if poster else ""
                section.append(f'<figure><video src="{escape(rel)}" controls loop muted playsinline preload="metadata"'
                               f'{poster_attr}></video><figcaption>{escape(label)}</figcaption></figure>')
            section.append("</div>")
        for metric in plot_metrics:
            if metric in clip.per_frame:
                plot = LinePlot(f"{clip.name}: per-frame {metric.upper()}", {metric.upper(): clip.per_frame[metric]},
                                "frame", metric.upper() + (" (dB)" if metric == "psnr" else ""))
                section.append(svg_line_plot(plot))
        section.append("</section>")
        body.append("".join(section))
    html = (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{escape(title)}</title>'
            f"<style>{_CSS}</style><script>{_JS}</script></head><body>{''.join(body)}{''.join(sections)}"
            "</body></html>\n")
    index = out_dir / "index.html"
    index.write_text(html, encoding="utf-8")
    return index
