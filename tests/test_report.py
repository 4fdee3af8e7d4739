"""The shared report writer: files written, JSON content, bad names."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from facedisk.model._report import Report, new_figure, to_jsonable


def test_report_writes_png_json_html(tmp_path):
    rep = Report(tmp_path / "r", "A <test> report")
    fig, ax = new_figure()
    x = np.arange(5)
    ax.plot(x, x**2)
    rep.add_heading("Curves")
    rep.add_text("Some text & more")
    p = rep.add_figure("curve", fig, "squares", data={"x": x, "y": x**2})
    img = np.zeros((20, 30, 3), np.uint8)
    img[..., 2] = 255  # red in BGR
    rep.add_image("red", img, "a red image")
    rep.add_table("dims", [["shape", 3, 0.5], ["texture", 40, 0.25]], header=["model", "dims", "share"])
    rep.add_json("n_params", np.int64(31))
    rep.add_json("ratios", np.array([0.5, np.nan]))
    page = rep.write()
    assert p.is_file() and cv2.imread(str(p)) is not None
    back = cv2.imread(str(tmp_path / "r" / "red.png"))
    assert back.shape == (20, 30, 3) and (back[..., 2] == 255).all() and (back[..., 0] == 0).all()
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    assert data["title"] == "A <test> report"
    assert data["n_params"] == 31 and data["ratios"] == [0.5, None]
    assert data["figures"]["curve"]["data"]["y"] == [0, 1, 4, 9, 16]
    assert data["tables"]["dims"]["rows"][1] == ["texture", 40, 0.25]
    text = page.read_text()
    assert "A &lt;test&gt; report" in text and "curve.png" in text and "red.png" in text and "<table>" in text
    # a table wider than the page scrolls in its own box (the tracker's iterations have 20 columns)
    assert text.count("<table>") == text.count("<div class='table'><table>") == 1
    assert ".table,pre{overflow-x:auto}" in text


def test_report_bad_input(tmp_path):
    rep = Report(tmp_path, "t")
    fig, _ = new_figure()
    rep.add_figure("a", fig)
    with pytest.raises(ValueError, match="already"):
        rep.add_figure("a", fig)
    with pytest.raises(ValueError, match="name"):
        rep.add_figure("../evil", fig)
    with pytest.raises(ValueError, match="every row"):
        rep.add_table("t", [[1, 2]], header=["a"])
    with pytest.raises(ValueError, match="image"):
        rep.add_image("img", np.zeros((3, 3, 2)))
    with pytest.raises(TypeError, match="JSON"):
        to_jsonable(object())
    with pytest.raises(ValueError, match="reserved"):
        rep.add_json("figures", 1)


def test_add_image_refuses_nan_and_empty_and_keeps_alpha_last(tmp_path):
    """A float image with NaN warned (a cast), an empty one was an OpenCV assertion, and an RGBA image
    (bgr=False) was reversed whole: alpha became blue."""
    import cv2

    from facedisk.model import Report

    rep = Report(tmp_path, "t")
    with pytest.raises(ValueError, match=r"^image: expected finite grey levels"):
        rep.add_image("nan", np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match=r"^image: expected a non-empty"):
        rep.add_image("empty", np.zeros((0, 4), np.uint8))
    rgba = np.zeros((4, 4, 4), np.uint8)
    rgba[..., 0], rgba[..., 3] = 200, 255  # opaque red
    bgra = cv2.imread(str(rep.add_image("rgba", rgba, bgr=False)), cv2.IMREAD_UNCHANGED)
    assert bgra[0, 0].tolist() == [0, 0, 200, 255]
    rep.add_image("nan", np.zeros((4, 4)))  # a refused image leaves its name free
