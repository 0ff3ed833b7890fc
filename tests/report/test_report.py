"""Report figures and the multi-page PDF from small synthetic tables."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from pypdf import PdfReader

from kinect_eval.evaluation.comparison import cell_map
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS
from kinect_eval.report.figures import (
    PAPER_COLOURS,
    figure4_segment_lengths,
    flatten_for_text,
    improvements_rows,
    joint_error_bars,
    paper_table3_columns,
    paper_table_pages,
    series_colour,
    write_report_pdf,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _table(rng, row_col, names, *, pooled=False, variants=("H", "noH")):
    rows = []
    for m in ("kinect2", "azure_kinect"):
        cols = [("raw", p, "") for p in (0.0, -80.0, 80.0)]
        if pooled:
            cols = [("raw", np.nan, "all")]
        cols += [("fusion", np.nan, v) for v in variants]
        for src, p, v in cols:
            for j in names:
                row = {"sensor_model": m, "source": src, "placement_deg": p, "variant": v,
                       row_col: j, "mean_mm": float(rng.uniform(20, 200)),
                       "sd_mm": float(rng.uniform(1, 50)), "n_frames": 300}
                if row_col == "segment":
                    row["length_sd_mm"] = float(rng.uniform(1, 30))
                rows.append(row)
    return pd.DataFrame(rows)


def _improvements():
    return pd.DataFrame([
        {"sensor_model": m, "variant": v, "placement_deg": p, "raw_total_mm": 120.0,
         "fused_total_mm": 100.0, "improvement_pct": 100 * 20 / 120}
        for m in ("azure_kinect", "kinect2") for v in ("noH", "H") for p in (80.0, -80.0)
    ])


def _lengths(rng):
    rows = []
    for m in ("kinect2", "azure_kinect"):
        for series in ("raw", "H", "noH", "H_gate"):
            for seg in SEGMENTS:
                n = 40
                rows.append(pd.DataFrame({
                    "sensor_model": m, "series": series, "segment": seg,
                    "length_m": 0.3 + rng.normal(0, 0.02 if series == "raw" else 0.005, n)}))
    return pd.concat(rows, ignore_index=True)


@pytest.fixture
def tables(rng):
    return (_table(rng, "joint", (*RETAINED_JOINTS, "total")),
            _table(rng, "segment", (*SEGMENTS, "total"), pooled=True),
            _improvements())


def test_figures_written(tmp_path, rng, tables):
    figure4_segment_lengths(_lengths(rng), tmp_path / "f4.pdf", tmp_path / "f4.png")
    joint_error_bars(tables[0], tmp_path / "bars.pdf", tmp_path / "bars.png")
    for stem in ("f4", "bars"):
        png = (tmp_path / f"{stem}.png").read_bytes()
        pdf = (tmp_path / f"{stem}.pdf").read_bytes()
        assert png.startswith(PNG_MAGIC) and len(png) > 10_000
        assert pdf.startswith(b"%PDF") and len(PdfReader(tmp_path / f"{stem}.pdf").pages) == 1
    # no temporary files left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "bars.pdf", "bars.png", "f4.pdf", "f4.png"]


def test_same_inputs_same_pdf_bytes(tmp_path, rng, tables):
    joint_error_bars(tables[0], tmp_path / "a.pdf", tmp_path / "a.png")
    joint_error_bars(tables[0], tmp_path / "b.pdf", tmp_path / "b.png")
    assert (tmp_path / "a.pdf").read_bytes() == (tmp_path / "b.pdf").read_bytes()


def test_paper_colours():
    assert series_colour("kinect2", "raw") == PAPER_COLOURS[("kinect2", "raw")] == "#8b0000"
    assert series_colour("azure_kinect", "noH") == "#008080"
    # variants outside the paper's: a hue per sensor model, a shade per variant
    others = ["H_gate", "noH_rts"]
    k2 = [series_colour("kinect2", v, others) for v in others]
    az = [series_colour("azure_kinect", v, others) for v in others]
    assert len(set(k2 + az)) == 4
    def rgb(c):
        return tuple(int(c[i:i + 2], 16) for i in (1, 3, 5))
    assert all(rgb(c)[0] > rgb(c)[2] for c in k2)  # Kinect 2: red-brown
    assert all(rgb(c)[2] > rgb(c)[0] for c in az)  # Azure: blue


def test_bold_cell_of_each_row():
    cells = {"kinect2": {
        "raw_0": {"neck": (10.0, 1.0, 5)},     # best but facing: never bold
        "raw_m80": {"neck": (40.0, 1.0, 5)},
        "raw_p80": {"neck": (30.0, 1.0, 5)},
        "fusion_H": {"neck": (35.0, 1.0, 5)},
        "fusion_noH": {"neck": (50.0, 1.0, 5)},
    }, "azure_kinect": {
        "raw_0": {"neck": (90.0, 1.0, 5)},
        "fusion_H": {"neck": (27.4, 1.0, 5)},
        "fusion_noH": {"neck": (26.6, 1.0, 5)},  # displayed 27 and 27: both bold
    }}
    (title, body, mask, groups), = paper_table_pages(cells, ["neck", "total"], title="T2")
    assert [g[0] for g in groups] == ["kinect2", "azure_kinect"]
    assert groups[0][1] == ["raw_0", "raw_m80", "raw_p80", "fusion_H", "fusion_noH"]
    assert body == [["Neck", "10 ± 1", "40 ± 1", "30 ± 1", "35 ± 1", "50 ± 1",
                     "90 ± 1", "27 ± 1", "27 ± 1"]]
    assert mask == [[False, False, False, True, False, False, False, True, True]]


def test_wide_tables_split_per_sensor(rng):
    t2 = _table(rng, "joint", (*RETAINED_JOINTS, "total"),
                variants=("H", "noH", "H_gate", "noH_gate_rts"))
    pages = paper_table_pages(cell_map(t2, "joint"), [*RETAINED_JOINTS, "total"], title="T2")
    assert [p[0] for p in pages] == ["T2: Kinect 2", "T2: Kinect 3 (Azure)"]
    assert all(len(p[1]) == 16 for p in pages)
    for _, body, mask, _ in pages:  # exactly one bold per row here (continuous values)
        assert all(sum(r) == 1 for r in mask)
        for row, m in zip(body, mask, strict=True):
            vals = [float(t.split(" ± ")[0]) for t in row[2:]]  # skip label and 0°
            assert m[2 + int(np.argmin(vals))]


def test_report_pdf_pages_and_text(tmp_path, rng, tables):
    t2, t3, impr = tables
    figure4_segment_lengths(_lengths(rng), tmp_path / "f4.pdf", tmp_path / "f4.png")
    joint_error_bars(t2, tmp_path / "bars.pdf", tmp_path / "bars.png")
    summary = {
        "session": "S01", "trials": 2, "mocap_frames": 1800,
        "sensors": [{"id": "k2_m80", "model": "kinect2", "placement_deg": -80.0}],
        "per_trial": [{"trial": "squat", "task": "squat", "mocap_frames": 900,
                       "time_offsets_s": {"k2_m80": {"offset_s": 0.0123, "trusted": True}},
                       "calibration": {"k2_m80": {"to_mocap_residual_mm": 3.25}},
                       "gated_joints": {"kinect2/H": 12}}],
    }
    out = tmp_path / "report.pdf"
    write_report_pdf(out, table2=t2, table3=t3, improvements=impr,
                     figure_pngs=[tmp_path / "f4.png", tmp_path / "bars.png"],
                     summary=summary, parameters={"options": {"frame": "body", "jobs": 1}},
                     versions={"kinect_eval": "0.1.0", "numpy": np.__version__})
    reader = PdfReader(out)
    # first page, Table 2 (10 columns: one page), Table 3 (6 columns), length SD,
    # improvements, 2 figures, appendix: summary, parameters, versions
    assert len(reader.pages) == 10
    texts = [p.extract_text() for p in reader.pages]
    assert "session S01" in texts[0] and "k2_m80 to mocap 3 mm" in texts[0]
    assert "k2_m80 +12 ms" in texts[0] and "trusted 1/1" in texts[0]
    assert "Conclusion" in texts[0] and "Table 2 total" in texts[0]
    assert "k2_m80: to_mocap_residual_mm=3.25" in texts[7]  # the raw dump: appendix
    assert "offset_s=0.0123" in texts[7] and "kinect2/H=12" in texts[7]
    texts = texts[:7] + texts[8:]
    assert "Elbow L" in texts[1] and "±" in texts[1] and "Fusion !H" in texts[1]
    assert "Kinect 3 (Azure)" in texts[1] and "−80°" in texts[1]
    first = f"{t2[t2['joint'] == 'elbow_l']['mean_mm'].iloc[0]:.0f} ±"
    assert first in texts[1]
    assert "Upper Arm R" in texts[2] and "raw (all)" in texts[2]
    assert "Segment-length SD" in texts[3]
    assert "16.7 %" in texts[4]
    assert "frame: body" in texts[7] or "options: frame=body" in texts[7]
    assert "numpy" in texts[8] and "Appendix C" in texts[8]
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_table3_keeps_pooled_raw_like_the_paper(rng):
    t3 = pd.concat([_table(rng, "segment", (*SEGMENTS, "total"), pooled=True),
                    _table(rng, "segment", (*SEGMENTS, "total"))])
    cols = paper_table3_columns(cell_map(t3, "segment"))
    assert sorted(cols["kinect2"]) == ["fusion_H", "fusion_noH", "raw"]
    # without pooled rows the placements stay
    only = paper_table3_columns(cell_map(_table(rng, "segment", ("hip_r",)), "segment"))
    assert "raw_m80" in only["azure_kinect"] and "raw" not in only["azure_kinect"]


def test_improvement_rows_in_paper_order():
    rows = improvements_rows(_improvements())
    assert [r[:3] for r in rows[:2]] == [["Kinect 2", "Fusion H", "−80°"],
                                         ["Kinect 2", "Fusion H", "+80°"]]
    assert rows[-1][:3] == ["Kinect 3 (Azure)", "Fusion !H", "+80°"]
    assert rows[0][5] == "16.7 %"


def test_flatten_for_text():
    lines = flatten_for_text({"a": 1, "b": {"c": 0.5, "d": "x"},
                              "per_trial": [{"trial": "t1", "n": {"k": [1, 2]}}]})
    assert lines == ["a: 1", "b: c=0.5, d=x", "per_trial[t1].n.k: 1, 2"]


def test_failed_write_leaves_nothing(tmp_path, tables):
    t2, t3, impr = tables
    from kinect_eval.errors import InputFileError

    with pytest.raises(InputFileError, match="not found"):
        write_report_pdf(tmp_path / "r.pdf", table2=t2, table3=t3, improvements=impr,
                         figure_pngs=[tmp_path / "missing.png"], summary={}, parameters={},
                         versions={})
    assert list(tmp_path.iterdir()) == []


def test_first_page_conclusion_from_the_totals(rng, tables):
    from kinect_eval.report.figures import conclusion_sentences

    t2, t3, _ = tables
    summary = {"per_trial": [
        {"calibration": {"a": {"to_mocap_residual_mm": 31.0}, "b": {"to_mocap_residual_mm": 52.4}},
         "time_offsets_s": {"a": {"offset_s": 0.01, "trusted": True},
                            "b": {"offset_s": 0.3, "trusted": False}}}]}
    s1, s2, s3 = conclusion_sentences(t2, t3, summary)
    # independent: best fused and best side-camera totals of Kinect 2 in Table 2
    k2 = t2[(t2["sensor_model"] == "kinect2") & (t2["joint"] == "total")]
    fused = k2[k2["source"] == "fusion"]["mean_mm"].min()
    side = k2[(k2["source"] == "raw") & (k2["placement_deg"] != 0)]["mean_mm"].min()
    assert f"reached {fused:.0f} mm against {side:.0f} mm" in s1
    assert f"{100 * (side - fused) / side:+.0f} %" in s1
    assert "Table 3" in s2 and "Kinect 2" in s2 and "Azure" in s2
    assert "31 to 52 mm" in s3 and "1 of 2 clock offsets were trusted (not: b)" in s3


def test_table_headers_fit_their_columns(rng):
    """Long variant names (noH_gate_rts next to noH_gate) stay inside their own column."""
    from kinect_eval.report.figures import TABLE2_CAPTION, _table_figures

    variants = ("H", "noH", "noH_gate", "noH_gate_rts", "H_gate_rts")
    t2 = _table(rng, "joint", (*RETAINED_JOINTS, "total"), variants=variants)
    pages = paper_table_pages(cell_map(t2, "joint"), [*RETAINED_JOINTS, "total"], title="T2")
    figs = _table_figures(pages, TABLE2_CAPTION, "Joint")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    checked = 0
    for fig in figs:
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        renderer = canvas.get_renderer()
        w = fig.bbox.width
        for t in fig.texts:
            gid = t.get_gid() or ""
            if not gid.startswith("header:") or not t.get_text():
                continue
            _, x0, x1 = gid.split(":")
            box = t.get_window_extent(renderer)
            assert float(x0) * w - 1 <= box.x0 and box.x1 <= float(x1) * w + 1, t.get_text()
            checked += 1
    assert checked >= 2 * (3 + len(variants))


def test_figures_are_vector_with_reference_and_unclipped_whiskers(tmp_path, rng, tables):
    from kinect_eval.report.figures import figure4, joint_errors_figure

    lengths = _lengths(rng)
    ref = pd.DataFrame({"sensor_model": "mocap", "series": "reference",
                        "segment": list(SEGMENTS) * 5, "length_m": 0.321})
    fig = figure4(pd.concat([lengths, ref], ignore_index=True))
    titles = [ax.get_title() for ax in fig.axes]
    assert sum(t.endswith("\nreference 321 mm") for t in titles) == len(SEGMENTS)
    dashed = [ln for ax in fig.axes for ln in ax.lines if ln.get_linestyle() == "--"]
    assert len(dashed) == len(SEGMENTS) and all(np.allclose(ln.get_ydata(), 0.321)
                                                for ln in dashed)
    assert "reference" in fig.texts[0].get_text() or "reference" in fig._suptitle.get_text()
    # whiskers: every bar's mean + SD is inside its axis
    t2 = tables[0].copy()
    t2.loc[t2["joint"] == "wrist_l", "sd_mm"] = 400.0
    bars = joint_errors_figure(t2)
    for ax in bars.axes:
        top = ax.get_ylim()[1]
        for line in ax.lines:
            ys = line.get_ydata()
            if len(ys):
                assert np.nanmax(ys) <= top + 1e-9
        assert ax.get_ylim()[0] == 0.0
    # the report's figure pages are vector: the only raster images are Fig. 4's fliers (one
    # small image per panel, rasterised on purpose so the page stays light), on one page
    out = tmp_path / "r.pdf"
    write_report_pdf(out, table2=tables[0], table3=tables[1], improvements=tables[2],
                     figure_pngs=[], summary={"session": "S"}, parameters={}, versions={},
                     lengths=pd.concat([lengths, ref], ignore_index=True))
    reader = PdfReader(out)
    images = set()
    for page in reader.pages:  # (the pages share one /XObject dictionary)
        xobj = page.get("/Resources", {}).get("/XObject", {}) or {}
        images |= {(xobj.raw_get(k).idnum if hasattr(xobj.raw_get(k), "idnum") else k)
                   for k in xobj if xobj[k].get_object().get("/Subtype") == "/Image"}
    assert len(images) <= len(fig.axes), (len(images), len(fig.axes))


def test_report_pages_render(tmp_path, rng, tables):
    """Every page renders with a PDF renderer this project did not write (pypdfium2)."""
    pdfium = pytest.importorskip("pypdfium2", reason="pypdfium2 (dev extra) not installed")
    out = tmp_path / "r.pdf"
    write_report_pdf(out, table2=tables[0], table3=tables[1], improvements=tables[2],
                     figure_pngs=[], summary={"session": "S"}, parameters={}, versions={},
                     lengths=_lengths(rng))
    doc = pdfium.PdfDocument(str(out))
    assert len(doc) == 10
    for i in range(len(doc)):
        img = doc[i].render(scale=0.4).to_pil()
        assert img.size[0] > 300 and np.unique(np.asarray(img.convert("L"))).size > 2


def test_the_first_page_counts_swaps_per_sensor() -> None:
    from kinect_eval.report.figures import overview_lines, swap_counts

    summary = {"session": "S", "trials": 2, "per_trial": [
        {"trial": "a", "task": "squat", "swaps": {
            "kinect2/noH_swap_gate": {"k2_m80": {"episodes": 2, "frames": 30},
                                      "k2_p80": {"episodes": 0, "frames": 0}},
            "kinect2/noH_swap_gate_rts": {"k2_m80": {"episodes": 2, "frames": 30}}}},
        {"trial": "b", "task": "squat", "swaps": {
            "kinect2/noH_swap_gate": {"k2_m80": {"episodes": 1, "frames": 12}}}}]}
    assert swap_counts(summary) == {"kinect2/noH_swap_gate": {"k2_m80": (3, 42),
                                                              "k2_p80": (0, 0)}}
    line = [ln for ln in overview_lines(summary) if "swaps" in ln]
    assert line and "k2_m80 3 episode(s), 42 frame(s)" in line[0]
