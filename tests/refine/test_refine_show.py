"""``onmodel refine show``: a PNG of one face's neighbourhood, and the bookmark subcommands of the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from onmodel.cli import main
from onmodel.paths import bundled_takes
from onmodel.refine.embedding import EmbedConfig, embed
from onmodel.refine.previews import previews
from onmodel.refine.show import draw, face_from_csv
from onmodel.refine.thumbnails import Thumbnailer, bar_chart
from onmodel.schema import ARKIT_NAMES, INDEX
from onmodel.takes import read_take


def test_show_writes_a_png_of_the_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "map.png"
    take = bundled_takes()[0]
    assert main(["refine", "show", str(take), "--row", "1500", "-o", str(out), "--bars", "--no-bookmarks"]) == 0
    assert str(out) in capsys.readouterr().out
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (900, 1500, 3)
    # the left part is the colour-coded map, not a blank canvas
    map_part = img[100:700, 100:800].reshape(-1, 3)
    assert len(np.unique(map_part // 16, axis=0)) > 50


def test_the_figure_holds_map_samples_face_and_five_labelled_previews(corpus: np.ndarray, manifold) -> None:
    emb = embed(corpus[1500], manifold, EmbedConfig(size=30))
    found = previews(emb)
    thumbs = Thumbnailer(48, use_renderer=False).images(np.vstack([emb.x0[None], [p.weights for p in found]]))
    fig = draw(emb, found, thumbs, "bars", "test")
    ax = fig.axes[0]
    labels = ax.get_legend_handles_labels()[1]
    assert any(lab.startswith("raw samples") for lab in labels)
    assert any(lab.startswith("their projections") for lab in labels)
    assert "the face (x0)" in labels
    assert {t.get_text() for t in ax.texts} >= {"1", "2", "3", "4", "5"}
    texts = " ".join(t.get_text() for a in fig.axes for t in a.texts)
    for p in found:  # every preview's top muscle is named with its amount
        if p.changes:
            assert p.changes[0].name in texts and f"{p.changes[0].delta:+.2f}" in texts
    assert sum(len(a.images) for a in fig.axes) == 1 + 6  # the map and six thumbnails


def test_a_bad_row_or_file_is_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    take = bundled_takes()[0]
    assert main(["refine", "show", str(take), "--row", "999999", "-o", str(tmp_path / "m.png")]) == 2
    assert "--row 999999 is out of range" in capsys.readouterr().err
    assert main(["refine", "show", str(tmp_path / "none.csv"), "-o", str(tmp_path / "m.png")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "m.png").exists()


def test_face_from_csv_reads_either_format_and_negative_rows(tmp_path: Path) -> None:
    livelink = bundled_takes()[0]
    take = read_take(livelink)
    arkit = tmp_path / "arkit.csv"
    rows = take.weights[[0, 7, -1]]
    arkit.write_text("time," + ",".join(ARKIT_NAMES) + "\n"
                     + "".join(f"{i / 60:.4f}," + ",".join(f"{v:.6f}" for v in row) + "\n"
                               for i, row in enumerate(rows)))
    assert read_take(arkit).format == "arkit" and take.format == "livelink"
    for path, row, expected in ((livelink, -1, take.weights[-1]), (livelink, 7, take.weights[7]),
                                (arkit, 1, rows[1]), (arkit, -1, rows[-1])):
        np.testing.assert_allclose(face_from_csv(path, row), expected, atol=1e-6, err_msg=f"{path.name} row {row}")


def test_bar_chart_thumbnail_shows_the_weights() -> None:
    face = np.zeros(52)
    face[INDEX["jawOpen"]] = 1.0
    img = bar_chart(face, 104, 80)
    assert img.shape == (80, 104, 3) and img.dtype == np.uint8
    coloured = (np.abs(img.astype(int) - 245).sum(axis=2) > 30)
    cols = np.flatnonzero(coloured[:-6].any(axis=0))  # above the baseline: only jawOpen's bar
    assert cols.size and (cols.max() - cols.min()) < 104 / 52 + 2


def test_bookmark_subcommands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = ["--db", str(tmp_path / "b.sqlite")]
    take = str(bundled_takes()[0])
    assert main(["refine", "bookmark", "list", *db]) == 0
    assert "no bookmarks" in capsys.readouterr().err
    assert main(["refine", "bookmark", "add", "smile", "--from", take, "--row", "10", *db]) == 0
    assert main(["refine", "bookmark", "add", "smile", "--from", take, *db]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["refine", "bookmark", "rename", "1", "grin", *db]) == 0
    assert main(["refine", "bookmark", "list", "--json", *db]) == 0
    assert '"name": "grin"' in capsys.readouterr().out
    out_csv = tmp_path / "marks.csv"
    assert main(["refine", "bookmark", "export", str(out_csv), *db]) == 0
    np.testing.assert_array_equal(read_take(out_csv).weights[0], read_take(take).weights[10])
    assert main(["refine", "bookmark", "delete", "grin", *db]) == 0
    assert main(["refine", "bookmark", "delete", "grin", *db]) == 2
    assert "no bookmark 'grin'" in capsys.readouterr().err
