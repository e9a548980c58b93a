import json
import re

import numpy as np

from contactflow.metrics.evaluate import Extractors, evaluate_clips
from contactflow.metrics.features import RandomImageEncoder
from contactflow.metrics.table import PAPER_COLUMNS, Table, TableRow
from contactflow.report import ClipEntry, LinePlot, svg_line_plot, write_report
from contactflow.report.html import SimpleTable


def _rows():
    values = {"dreamsim": 0.039, "fid": 75.17, "fvd16": 412.0, "psnr": 23.37, "ssim": 0.884, "lpips": 0.160}
    return [TableRow("CF + VACE", "Wan 2.1 14B", "7ch", values, {"fvd16": "N=25/25 clips, 16f"}),
            TableRow("Kinema4D", "Wan 2.1 14B 4DNeX", "Robot Pointmap", {"dreamsim": 0.043, "psnr": 20.17})]


def test_markdown_table_has_paper_columns_bold_best_and_n_notes():
    md = Table("Evaluation", _rows(), note="25 clips").to_markdown()
    header = md.splitlines()[2]
    assert [c.header for c in PAPER_COLUMNS] == ["DreamSim", "FID", "FVD", "PSNR", "SSIM", "LPIPS"]
    assert "DreamSim ↓" in header and "PSNR ↑" in header
    assert "**0.039**" in md and "**23.37**" in md and "412.00 (N=25/25 clips, 16f)" in md
    kinema = next(line for line in md.splitlines() if line.startswith("| Kinema4D"))
    assert kinema.count("| – ") == 4  # FID, FVD, SSIM, LPIPS not computed: dashes, not zeros
    assert "0.000" not in kinema


def test_table_json_round_trip(tmp_path):
    table = Table("Evaluation", _rows())
    table.write(tmp_path / "t.md", tmp_path / "t.json")
    back = Table.read_json(tmp_path / "t.json")
    assert back.to_dict() == table.to_dict()
    assert (tmp_path / "t.md").read_text() == table.to_markdown()


def test_row_from_eval_result_carries_n_and_clip_length():
    rng = np.random.default_rng(0)
    gt = {f"c{i}": rng.integers(0, 256, (4, 16, 16, 3), dtype=np.uint8) for i in range(3)}
    r = evaluate_clips(gt, gt, None, ["psnr", "fid"], Extractors(fid=RandomImageEncoder(dim=4)))
    row = TableRow.from_result(r, "CF", "tiny")
    assert row.values["psnr"] == 100.0 and row.notes["fid"] == "N=12/12 frames, 4f"


def test_svg_plot_is_well_formed_and_handles_gaps():
    svg = svg_line_plot(LinePlot("PSNR", {"clip": [20.0, 21.5, float("nan"), 22.0, 23.0]}, y_label="dB"))
    assert svg.startswith("<svg") and svg.endswith("</svg>") and svg.count("<polyline") == 2
    import xml.etree.ElementTree as ET

    ET.fromstring(svg)
    assert "no data" in svg_line_plot(LinePlot("empty"))


def test_write_report_is_self_contained_with_relative_videos(tmp_path):
    frames = np.zeros((5, 30, 41, 3), np.uint8)  # odd width gets padded for H.264
    entry = ClipEntry("ep 1/a", {"ground truth": frames, "prediction": frames + 50, "contact flow": frames + 100},
                      {"psnr": [30.0, 31.0, 29.0, 28.0, 30.5]}, caption="PSNR 29.7")
    index = write_report(tmp_path / "rep", "demo", [Table("T", _rows()), SimpleTable("S", ["a", "b"], [["1", "2"]])],
                         [entry], plots=[LinePlot("all", {"x": [1.0, 2.0]})], notes=["protocol"])
    html = index.read_text()
    srcs = re.findall(r'<video src="([^"]+)"', html)
    assert len(srcs) == 3 and all(s.startswith("assets/") and (tmp_path / "rep" / s).is_file() for s in srcs)
    assert html.count("<svg") == 2 and "per-frame PSNR" in html and "<b>0.039</b>" in html
    assert not re.search(r'(src|href)="(https?:)?//', html)
    assert json.dumps(html)  # plain text


def test_plot_axis_ticks_enclose_every_value():
    from contactflow.report.svg import _nice_ticks

    for lo, hi in [(21.3, 44.2), (0.0, 15.0), (0.5012, 0.5199), (-3.0, 100.0)]:
        ticks = _nice_ticks(lo, hi)
        assert ticks[0] <= lo and ticks[-1] >= hi and len(ticks) >= 2


def test_video_posters_show_the_last_frame_where_rollouts_differ(tmp_path):
    from PIL import Image

    frames = np.zeros((4, 16, 16, 3), np.uint8)
    frames[-1] = 200  # only the last frame is bright
    index = write_report(tmp_path / "rep", "demo", [], [ClipEntry("ep", {"prediction": frames}, {}, caption="")])
    posters = re.findall(r'poster="([^"]+)"', index.read_text())
    assert len(posters) == 1
    assert np.asarray(Image.open(tmp_path / "rep" / posters[0]).convert("RGB")).mean() > 150
