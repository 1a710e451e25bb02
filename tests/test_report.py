"""Tests of keyframe_lfd.report: the HTML of a run and of an experiment, and the page in a real
browser (headless Chromium, Debian's ``chromium``, driven by playwright with that executable).

The run and experiment folders are written by hand here (a few log records, a summary, small
PNG figures drawn with matplotlib, a GIF and a WebM video), so the tests need no simulation.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from browser import open_page
from keyframe_lfd.cli import main
from keyframe_lfd.report import detect, write_report


# ------------------------------------------------------------------------------------- folders
def _episode(e: int, oracle: float, goal: float, forgotten: bool = False) -> dict:
    return {
        "episode": e,
        "oracle_success_rate": oracle,
        "goal_acceptance_rate": goal,
        "coverage": 1e-26 * (1 + e),
        "accepted_samples": e,
        "forgotten": forgotten,
        "n_states": 4,
        "sample_acceptance_rate": None if e == 0 else 0.5,
        "mean_lambda": None if e == 0 else 1.1,
    }


def _attempt(rng: np.random.Generator, g: int | None, oracle: bool | None, reason: str) -> dict:
    return {
        "sample": rng.normal(size=(4, 7)).round(4).tolist(),
        "object_pose": [0.55, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0],
        "log_likelihood": None if g is None else (-10.5 if g else -2400.0),
        "g": g,
        "oracle": oracle,
        "reason": reason,
    }


#: (episode, iteration, g, oracle, reason) of the synthetic run's sampled executions
ITERATIONS = [
    (1, 1, 1, True, "lid closed (-0.0 deg)"),
    (1, 2, 0, False, "lid open 95.0 deg (> 10 deg from closed)"),
    (2, 1, 1, False, "lid open 12.0 deg (> 10 deg from closed)"),
    (2, 2, 0, True, "lid closed (-0.2 deg)"),
    (2, 3, 1, True, "lid closed (0.1 deg)"),
]


#: (width, height) in pixels of each figure the folders below save, by file name: the figure's
#: size in inches times the dots per inch it was saved with.
FIGURE_PIXELS: dict[str, tuple[int, int]] = {}
#: The frames of the before/after videos: (width, height) and how many.
VIDEO_SIZE, VIDEO_FRAMES = (32, 24), 4


def _save(fig, path: Path, dpi: int = 60) -> None:
    fig.savefig(path, dpi=dpi)
    w, h = fig.get_size_inches() * dpi
    FIGURE_PIXELS[path.name] = (round(w), round(h))


def make_run(path: Path, videos: bool = True) -> Path:
    import imageio.v2 as imageio

    from keyframe_lfd.plots import plot_coverage, plot_success

    rng = np.random.default_rng(0)
    path.mkdir(parents=True)
    config = {"n_episodes": 2, "n_iterations": 2, "adaptive": True, "alpha": 0.5, "k": 10}
    meta = {"skill": "close-box", "kind": "bad", "seed": 7, "demos": "teacher:bad"}
    (path / "config.json").write_text(json.dumps({"improve": config, **meta}))
    episodes = [_episode(0, 0.2, 0.1), _episode(1, 0.5, 0.4), _episode(2, 0.9, 0.8, True)]
    summary = {**meta, "config": config, "initial": episodes[0], "episodes": episodes[1:]}
    summary.update({"stopped_early": False, "done": True})
    (path / "summary.json").write_text(json.dumps(summary))
    log = []
    for e in range(3):
        if e:
            for ep, it, g, oracle, reason in ITERATIONS:
                if ep == e:
                    log.append(
                        {
                            "type": "iteration",
                            "episode": ep,
                            "iteration": it,
                            "r": 0.5,
                            "lambda": 1.0 + 0.1 * it,
                            "coverage": 1e-26,
                            **_attempt(rng, g, oracle, reason),
                        }
                    )
        evaluation = [_attempt(rng, 0, False, "lid open"), _attempt(rng, 1, True, "lid closed")]
        log.append({"type": "episode", **episodes[e], "evaluation": evaluation})
    (path / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log))
    iterations = [r for r in log if r["type"] == "iteration"]
    _save(plot_success(episodes, title="Self-improvement close-box"), path / "success.png")
    _save(plot_coverage(iterations, episodes), path / "coverage.png")
    if videos:
        (w, h), n = VIDEO_SIZE, VIDEO_FRAMES
        frames = [np.full((h, w, 3), (40 * i, 90, 200 - 40 * i), dtype=np.uint8) for i in range(n)]
        imageio.mimsave(path / "before.gif", frames, duration=0.2)
        _webm(path / "after.webm", frames)
    return path


def _webm(path: Path, frames: list[np.ndarray]) -> None:
    """A VP9 WebM (a video every Chromium build decodes)."""
    import av  # a test dependency (the lerobot-export extra)

    with av.open(str(path), "w", format="webm") as c:
        s = c.add_stream("libvpx-vp9", rate=5)
        s.width, s.height, s.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def make_experiment(path: Path) -> Path:
    from keyframe_lfd.plots import plot_success_across_seeds

    path.mkdir(parents=True)
    runs = [
        {
            "seed": s,
            "skill": "pour",
            "kind": "bad",
            "oracle_success_rate": [0.0, 0.3, 0.8],
            "goal_acceptance_rate": [0.0, 0.2, 0.7],
            "coverage": [1e-26, 2e-26],
            "forgotten_at": None,
            "episode_first_80_oracle": 2,
            "episode_first_80_goal": None,
            "wall_time_s": 12.0,
            "k": 10,
            "samples": {"n": 10, "oracle_successes": 3, "goal_accepted": 2},
        }
        for s in (0, 1)
    ]
    variant = {
        "runs": runs,
        "errors": [],
        "median_episode_first_80_oracle": 2.0,
        "seeds_reaching_80_within_10": 2,
        "median_initial_oracle": 0.0,
        "median_final_oracle": 0.8,
        "min_oracle_after_start": 0.3,
        "seeds_forgetting_user_data": 0,
        "median_episode_forgotten": None,
        "median_sample_oracle_successes": 3.0,
        "median_sample_goal_accepted": 2.0,
        "median_samples": 10.0,
    }
    rec = {"tp": 5, "tn": 12, "fp": 1, "fn": 2, "n": 20, "accuracy": 0.85}
    rec.update({"precision": 5 / 6, "recall": 5 / 7})
    summary = {
        "experiment": "fig8",
        "papers": {"pour adaptive": "initial 0%, successful after 3 episodes"},
        "seeds": [0, 1],
        "overrides": {"n_episodes": 2},
        "variants": {"pour adaptive": variant},
        "errors": [],
        "recognition": {"pour": rec},
        "wall_time_s": 30.0,
    }
    (path / "summary.json").write_text(json.dumps(summary))
    curves = {"pour adaptive": [r["oracle_success_rate"] for r in runs]}
    fig = plot_success_across_seeds(curves, title="fig8: pour", paper={"pour adaptive": {3: 0.8}})
    _save(fig, path / "fig8_pour_success.png")
    return path


@pytest.fixture(scope="module")
def run_report(tmp_path_factory) -> Path:
    return write_report(make_run(tmp_path_factory.mktemp("r") / "run"))


# ------------------------------------------------------------------------------------ the HTML
def test_detects_what_a_folder_is(tmp_path):
    assert detect(make_run(tmp_path / "run", videos=False)) == "run"
    assert detect(make_experiment(tmp_path / "exp")) == "experiment"
    with pytest.raises(ValueError, match="not a run folder .* nor an experiment folder"):
        detect(tmp_path)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "summary.json").write_text('{"episodes": []}')  # a summary without a log
    with pytest.raises(ValueError, match="not a run folder"):
        write_report(tmp_path / "x")
    assert not (tmp_path / "x" / "report.html").exists()


def test_run_report_is_self_contained(run_report):
    text = run_report.read_text()
    # every src is inline; no link or script is loaded from anywhere
    srcs = re.findall(r'\ssrc="([^"]*)"', text)
    assert len(srcs) == 4 and all(s.startswith("data:") for s in srcs)
    assert not re.search(r"(src|href)=\"(https?:|//)", text)
    assert "<link" not in text and "@import" not in text and "url(" not in text


def test_run_report_holds_every_iteration_and_the_paper(run_report):
    text = run_report.read_text()
    rows = re.findall(r'<tr class="(accepted|rejected)" data-g="(\d)" data-oracle="(\w+)"', text)
    assert [(int(g), o) for _, g, o in rows] == [
        (g, str(int(oracle))) for _, _, g, oracle, _ in ITERATIONS
    ]
    assert "lid open 95.0 deg" in text  # the reason
    assert "1.300" in text  # lambda of iteration 3 (1.0 + 0.1 * 3)
    # the paper's close-box values (experiments.PAPER) beside ours: fig7 from the bad model
    assert "initial success (bad model, Fig. 7)" in text and ">40%<" in text and ">20%<" in text
    # the run's held and first episodes at >= 80% (0.2, 0.5, 0.9: both episode 2)
    assert "held &gt;= 80% from episode 2; first &gt;= 80%: 2" in text
    assert "93%" in text  # the paper's recognition accuracy for close-box
    # the recognition table counts every monitored execution: 5 iterations + 3 x 2 evaluations
    tp = sum(1 for _, _, g, o, _ in ITERATIONS if g and o) + 3
    tn = sum(1 for _, _, g, o, _ in ITERATIONS if not g and not o) + 3
    conf = re.search(r'<table class="confusion">.*?</table>', text, re.S).group(0)
    cells = re.findall(r"<td>([^<]*)</td>", conf)
    assert cells[:6] == ["close-box", "11", str(tp), "1", "1", str(tn)]


def test_experiment_report_pairs_variants_with_the_paper(tmp_path):
    text = write_report(make_experiment(tmp_path / "exp")).read_text()
    # the paper's text, as run_experiment stores it
    assert "initial 0%, successful after 3 episodes" in text
    # our recognition (17 of 20, with its 95% Wilson interval) beside the paper's for pour
    assert ">85% (64-95%), 17/20<" in text and ">91%<" in text
    assert "data:image/png;base64," in text
    assert "0% 30% 80%" in text  # a run's curve


def test_cli_report(tmp_path, capsys):
    run = make_run(tmp_path / "run", videos=False)
    assert main(["report", str(run)]) == 0
    assert (run / "report.html").is_file()
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "not a run folder" in err


# ------------------------------------------------------------------ the paper's rows, a backend's
def test_the_paper_beside_a_run_is_looked_up_by_skill_and_kind():
    from keyframe_lfd.report.run import paper_for_run

    assert paper_for_run("close-box", "good", True)[0] == (
        "initial success (good model, Fig. 7)",
        "100%",
    )
    assert paper_for_run("close-box", "bad", True)[0][1] == "40%"
    robot = paper_for_run("close-box", "bad-robot", False)
    assert [what for what, _ in robot] == [
        "initial success (robot, bad model, Fig. 8)",
        "outcome (Fig. 8)",
        "goal-model recognition accuracy",
    ]
    assert paper_for_run("pour", "bad", True)[1] == (
        "episodes to a successful model (adaptive, Fig. 8)",
        "3",
    )
    assert paper_for_run("pour", "good", False)[1][1] == "4"
    assert paper_for_run("pour", "bad", True)[2] == ("goal-model recognition accuracy", "91%")
    assert paper_for_run("metaworld:box-close-v3", "bad", True) == []


def test_a_backends_record_is_in_the_settings_only_when_it_recorded_one():
    from keyframe_lfd.report.run import _backend_settings

    assert _backend_settings("close-box", {"skill": "close-box"}) == []
    assert _backend_settings("metaworld:box-close-v3", {}) == []
    record = {"metaworld": {"config": {}, "version": "3.1.1"}}
    assert _backend_settings("metaworld:box-close-v3", record) == [
        ["Meta-World", "3.1.1"],
        ["Meta-World settings changed", "none"],
    ]


def test_the_formatters():
    from keyframe_lfd.report import num, num_ci, pct, pct_ci, rate

    assert (pct(0.8), pct(None), pct(float("nan"))) == ("80%", "-", "-")
    assert (num(None), num(float("inf")), num(0.5, ".2f")) == ("-", "never", "0.50")
    assert pct_ci(0.8, (0.49, 0.94)) == "80% (49-94%)" and pct_ci(0.8, (0.8, 0.8)) == "80%"
    assert num_ci(6, (4, None)) == "6 (4-never)"
    assert rate(17, 20) == "85% (64-95%), 17/20" and rate(0, 0) == "-"


# ------------------------------------------------------------------ every image and video decodes
def _decode(data: bytes, suffix: str) -> tuple[tuple[int, int], int]:
    """(width, height) and the number of frames of an image or video, every frame decoded:
    Pillow for PNG and GIF (a truncated or damaged file raises), PyAV for videos."""
    import io

    if suffix in (".png", ".gif"):
        from PIL import Image, ImageSequence

        with Image.open(io.BytesIO(data)) as img:
            img.verify()  # the chunks' checksums
        with Image.open(io.BytesIO(data)) as img:
            assert img.format == suffix[1:].upper()
            n = 0
            for frame in ImageSequence.Iterator(img):
                frame.load()
                n += 1
            return img.size, n
    import av

    with av.open(io.BytesIO(data)) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert frames and len({f.shape for f in frames}) == 1
    return (frames[0].shape[1], frames[0].shape[0]), len(frames)


def assert_media_whole(folder: Path, expected: dict[str, tuple[tuple[int, int], int]]) -> None:
    """Every figure and video of ``folder``'s reports decodes whole, at ``expected`` (name ->
    ((width, height), frames)): the files report.md links, and report.html's data URIs, which
    must be those files byte for byte."""
    import base64

    md = (folder / "report.md").read_text()
    linked = re.findall(r"\]\(([^)\s]+)\)", md)
    assert sorted(linked) == sorted(expected)
    for name in linked:
        assert _decode((folder / name).read_bytes(), Path(name).suffix) == expected[name], name
    html = (folder / "report.html").read_text()
    uris = re.findall(r'\ssrc="data:([a-z]+/[a-z0-9]+);base64,([^"]*)"', html)
    assert len(uris) == len(linked)
    by_bytes = {(folder / name).read_bytes(): name for name in linked}
    for mime, b64 in uris:
        data = base64.b64decode(b64, validate=True)
        assert data in by_bytes, f"a {mime} of report.html is none of the folder's files"
        name = by_bytes[data]
        assert _decode(data, Path(name).suffix) == expected[name], name


def test_every_figure_and_video_of_a_run_report_decodes_whole(run_report):
    folder = run_report.parent
    figures = {n: (FIGURE_PIXELS[n], 1) for n in ("success.png", "coverage.png")}
    videos = {n: (VIDEO_SIZE, VIDEO_FRAMES) for n in ("before.gif", "after.webm")}
    assert_media_whole(folder, {**figures, **videos})


def test_every_figure_of_an_experiment_report_decodes_whole(tmp_path):
    from keyframe_lfd import plots
    from keyframe_lfd.experiments import run_experiment

    folder = make_experiment(tmp_path / "exp")
    write_report(folder)
    assert_media_whole(
        folder, {"fig8_pour_success.png": (FIGURE_PIXELS["fig8_pour_success.png"], 1)}
    )
    # an experiment's own figure, saved by run_experiment: the size matplotlib gives it at the
    # dots per inch the PNG declares
    folder = tmp_path / "fig5"
    run_experiment("fig5", folder, show_progress=False)
    from PIL import Image

    with Image.open(folder / "fig5.png") as img:
        dpi = img.info["dpi"]
    w, h = plots.plot_step_size().get_size_inches() * np.asarray(dpi)
    assert_media_whole(folder, {"fig5.png": ((round(w), round(h)), 1)})


# ---------------------------------------------------------------------------------- the browser
def test_run_report_in_chromium(browser_page, run_report, tmp_path):
    t0 = time.perf_counter()
    page, seen = open_page(browser_page, run_report)
    assert seen["errors"] == []
    # nothing is fetched but the page itself (data: URIs are not requests)
    assert [u for u in seen["requests"] if not u.startswith("data:")] == [run_report.as_uri()]
    images = page.evaluate(
        "Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth])"
    )
    assert len(images) == 3 and all(ok and w > 0 for _, ok, w in images), images
    assert any(alt.startswith("before") for alt, _, _ in images)  # the GIF decodes as an image
    page.wait_for_function(
        "Array.from(document.querySelectorAll('video')).every(v => v.readyState >= 2)",
        timeout=10_000,
    )
    videos = page.evaluate(
        "Array.from(document.querySelectorAll('video')).map(v => [v.videoWidth, v.error])"
    )
    assert videos == [[32, None]]  # the WebM decoded, at its size

    def shown() -> int:
        return page.locator("#iterations tbody tr:not([hidden])").count()

    assert shown() == len(ITERATIONS)
    assert page.locator("#filter-count").inner_text() == "5 of 5 iterations"
    page.select_option("#filter-verdict", "1")
    assert shown() == sum(1 for it in ITERATIONS if it[2] == 1)
    page.select_option("#filter-oracle", "0")  # accepted and failed: one false positive
    assert shown() == 1
    assert "12.0 deg" in page.locator("#iterations tbody tr:not([hidden])").inner_text()
    page.select_option("#filter-verdict", "")
    page.select_option("#filter-oracle", "")
    page.fill("#filter-text", "95.0 deg")
    assert shown() == 1
    page.fill("#filter-text", "")
    page.select_option("#filter-episode", "2")
    assert shown() == 3
    assert page.locator("#filter-count").inner_text() == "3 of 5 iterations"

    # the screenshot shows the plot: matplotlib's blue oracle curve (C0, #1f77b4) is in it
    shot = tmp_path / "success.png"
    page.locator("figure img").first.screenshot(path=str(shot))
    import matplotlib.image as mpimg

    pixels = (mpimg.imread(shot)[..., :3] * 255).round()
    blue = np.abs(pixels - [31, 119, 180]).sum(axis=-1) < 30
    assert blue.sum() > 50, blue.sum()
    page.screenshot(path=str(tmp_path / "page.png"), full_page=True)
    assert (tmp_path / "page.png").stat().st_size > 10_000
    page.close()
    print(f"run report in Chromium: {time.perf_counter() - t0:.2f} s")


def test_experiment_report_in_chromium(browser_page, tmp_path):
    report = write_report(make_experiment(tmp_path / "exp"))
    page, seen = open_page(browser_page, report)
    assert seen["errors"] == []
    images = page.evaluate("Array.from(document.images).map(i => i.naturalWidth)")
    assert images and all(w > 0 for w in images)
    assert page.locator("table").count() >= 4
    page.close()
