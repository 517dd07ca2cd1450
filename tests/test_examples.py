"""Every script in examples/ runs off-screen (MPLBACKEND=Agg) and writes its figures."""

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_there_are_examples():
    assert any(p.name == "chaotic_lattice.py" for p in EXAMPLES)


@pytest.mark.slow
@pytest.mark.parametrize("script", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs(script, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, str(script), "--out", str(tmp_path)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, f"{script.name} failed:\n{proc.stdout}\n{proc.stderr}"
    assert proc.stdout.strip(), f"{script.name} printed nothing"
    pngs = sorted(tmp_path.rglob("*.png"))
    assert pngs, f"{script.name} wrote no PNG into --out"
    for png in pngs:
        data = png.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 1000, png.name


def _load_example(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_output_feedback_bands_are_ordered_percentiles():
    import numpy as np

    of = _load_example("output_feedback")
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(5, 200, 7))  # nodes, runs, time points
    groups = [[0, 4], [1, 3], [2]]
    b = of.bands(samples, groups)
    assert b.shape == (3, 3, 7)  # groups, (5 %, median, 95 %), time
    assert np.all(b[:, 0] <= b[:, 1]) and np.all(b[:, 1] <= b[:, 2])
    # a pair's band is that of its pooled runs
    pooled = np.percentile(samples[[0, 4]].reshape(-1, 7), [5, 50, 95], axis=0)
    assert np.allclose(b[0], pooled)
    # the groups follow the mirror symmetry of the noise-free response, and only that
    x = np.array([[1.0, 0.5], [2.0, 1.0], [3.0, 0.0], [2.0, 1.0], [1.0, 0.5]])
    assert of.mirror_groups(x) == groups
    x[4, 1] += 0.01
    assert of.mirror_groups(x) == [[0], [4], [1, 3], [2]]


@pytest.mark.slow
def test_output_feedback_figure_titles_fit_their_panels(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    of = _load_example("output_feedback")
    assert of.main(["--out", str(tmp_path), "--runs", "20", "--steps", "15"]) == 0
    fig = plt.gcf()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert len(axes) == 6
    boxes = [ax.title.get_window_extent(renderer) for ax in axes]
    for ax, box in zip(axes, boxes, strict=True):
        frame = ax.get_window_extent(renderer)
        assert frame.x0 - 1 <= box.x0 and box.x1 <= frame.x1 + 1, ax.get_title()
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b)
    # bands, not single runs: every state and error panel shades its groups
    for ax in axes:
        if not ax.get_title().startswith("(d)"):
            assert len(ax.collections) >= 3, ax.get_title()
    plt.close(fig)
