"""imgpipe.inspect on synthetic outputs with known answers: the model, the metrics (AUPRO by hand), the files, the CLI."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest
from sklearn.metrics import roc_auc_score
from typer.testing import CliRunner

from imgpipe.cli import app
from imgpipe.dataset.records import ShotRecord, Status, write_dataset_manifest
from imgpipe.inspect import (
    anomaly_image,
    gumbel_quantile,
    aupro,
    image_auroc,
    load_model,
    pixel_auroc,
    pro_curve,
    save_model,
    score_map,
    score_output,
    train_model,
)
from imgpipe.inspect.run import evaluate_maps, read_inspect_csv
from imgpipe.workspace import INSPECT_NAME, Workspace, anomaly_name, output_name

SIZE = 96  # output px (the cell's 500 x 500, reduced)


def _base(seed: int = 0) -> np.ndarray:
    """A textured 'part' (grey levels 40..200) with edges, float32 (SIZE, SIZE)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    img = 90 + 40 * np.sin(xx / 7.0) * np.cos(yy / 11.0) + 0.4 * xx
    img[20:40, 50:80] += 50  # a raised pad: sharp edges, where misalignment shows
    tex = cv2.GaussianBlur(rng.normal(0, 8, (SIZE, SIZE)).astype(np.float32), (0, 0), 1.2)
    return np.clip(img + tex, 0, 255).astype(np.float32)


def _part(base: np.ndarray, rng: np.random.Generator, *, shift_px: float = 0.3, noise: float = 2.0,
          defect: tuple[int, int] | None = None, contrast: float = 40.0, radius: int = 2) -> np.ndarray:
    """One good part's output: the base shifted by up to ``shift_px`` (subpixel), a gain, noise; a defect
    disc of ``radius`` px at (x, y) when given (``contrast`` grey levels darker)."""
    dx, dy = rng.uniform(-shift_px, shift_px, 2)
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    img = cv2.warpAffine(base, M, (SIZE, SIZE), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    img = img * rng.uniform(0.98, 1.02) + rng.normal(0, noise, img.shape)
    if defect is not None:
        yy, xx = np.mgrid[0:SIZE, 0:SIZE]
        img[(xx - defect[0]) ** 2 + (yy - defect[1]) ** 2 <= radius ** 2] -= contrast
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def data():
    base = _base()
    rng = np.random.default_rng(42)
    train = [_part(base, rng) for _ in range(20)]
    good = [_part(base, rng) for _ in range(20)]
    centres = [(int(x), int(y)) for x, y in rng.integers(10, SIZE - 10, (20, 2))]
    bad = [_part(base, rng, defect=c) for c in centres]
    return train, good, bad, centres


def test_the_model_finds_each_seeded_defect_where_it_is_and_passes_new_good_parts(data):
    train, good, bad, centres = data
    m = train_model(train)
    assert m.n_train == 20 and len(m.held_out_scores) == 20
    assert m.threshold_z == pytest.approx(max(3.0, gumbel_quantile(m.held_out_scores, m.false_alarm_p) * m.margin))  # cross-fitted, floored at 3 z
    for img in good:
        s = score_output(m, img)
        assert s.verdict == "good" and s.score <= 1.0 and not s.blobs
    for img, (x, y) in zip(bad, centres):
        s = score_output(m, img)
        assert s.verdict == "defect" and s.score > 1.0
        b = s.blobs[0]
        assert abs(b.centre_px[0] - x) <= 1.5 and abs(b.centre_px[1] - y) <= 1.5, (b, (x, y))
        assert 5 <= b.area_px <= 60  # a 13 px disc, grown by the 3 px box filter
        bx, by, bw, bh = b.bbox_px
        assert bx <= b.peak_px[0] < bx + bw and by <= b.peak_px[1] < by + bh
        assert s.map[b.peak_px[1], b.peak_px[0]] == pytest.approx(b.score)
        assert len(s.blobs) == 1
    scores = [score_output(m, i).score for i in good + bad]
    assert image_auroc(scores, [False] * 20 + [True] * 20) == 1.0


def test_the_tolerance_absorbs_misalignment_that_a_plain_median_calls_a_defect():
    base = _base(1)
    rng = np.random.default_rng(7)
    train = [_part(base, rng, shift_px=0.3) for _ in range(12)]
    shifted = _part(base, np.random.default_rng(3), shift_px=0.0)
    shifted = np.roll(shifted, 1, axis=1)  # a whole-pixel misregistration: every edge moves by 1 px
    shifted[:, 0] = shifted[:, 1]
    strict = train_model(train, tolerance_px=0)
    tolerant = train_model(train, tolerance_px=1)
    assert score_output(strict, shifted).verdict == "defect"  # the pad's edges light up
    assert score_output(tolerant, shifted).verdict == "good"


def test_colour_scores_a_defect_that_luma_cannot_see():
    base = _base(2)
    rng = np.random.default_rng(5)
    def colour(img, tint=None):
        c = np.dstack([img, img, img]).astype(np.int16)
        if tint is not None:  # +30 blue, -15.3 red: the BT.601 luma (0.114 B + 0.587 G + 0.299 R) stays put
            c[40:46, 40:46, 0] += 30
            c[40:46, 40:46, 2] -= 15
            c[40:46, 40:46, 1] += round((15 * 0.299 - 30 * 0.114) / 0.587)
        return np.clip(c, 0, 255).astype(np.uint8)
    train = [colour(_part(base, rng)) for _ in range(10)]
    bad = colour(_part(base, rng), tint=True)
    assert score_output(train_model(train, channels="grey"), bad).verdict == "good"
    s = score_output(train_model(train, channels="colour"), bad)
    assert s.verdict == "defect" and abs(s.blobs[0].centre_px[0] - 42.5) < 1.5


def test_gain_normalisation_absorbs_a_brighter_part_but_not_a_defect(data):
    train, good, bad, centres = data
    brighter = np.clip(good[0].astype(np.float32) * 1.2, 0, 255).astype(np.uint8)  # albedo and light: +20 %
    # the shading removal (a high-pass) takes a gain's mean off too: compare without it
    plain, normalised = train_model(train, normalise_gain=False, highpass_px=0), train_model(train, highpass_px=0)
    assert score_output(plain, brighter).verdict == "defect"  # every bright pixel is 'out of range'
    assert score_output(normalised, brighter).verdict == "good"
    assert score_output(train_model(train), brighter).verdict == "good"  # the defaults
    dim_bad = np.clip(bad[0].astype(np.float32) * 0.93, 0, 255).astype(np.uint8)
    s = score_output(normalised, dim_bad)
    assert s.verdict == "defect" and len(s.blobs) == 1
    assert abs(s.blobs[0].centre_px[0] - centres[0][0]) <= 1.5


def test_removing_each_parts_own_shading_finds_small_defects_the_shading_hides(tmp_path):
    """Each part has its own slow shading (coarse grain, light across the view: +-25 grey levels over
    ~15 px), as the twin's parts do. Left in, it sets every pixel's spread and a small pit hides under
    it; taken off (``highpass_px``), the spread is the noise's and the pit stands out."""
    base = _base(4)
    rng = np.random.default_rng(11)

    def shaded(img: np.ndarray) -> np.ndarray:
        field = cv2.GaussianBlur(rng.normal(0, 1, (SIZE, SIZE)).astype(np.float32), (0, 0), 15.0)
        field *= 25.0 / max(1e-6, float(np.abs(field).max()))
        return np.clip(img.astype(np.float32) + field, 0, 255).astype(np.uint8)

    train = [shaded(_part(base, rng)) for _ in range(20)]
    good = [shaded(_part(base, rng)) for _ in range(10)]
    centres = [(int(x), int(y)) for x, y in rng.integers(12, SIZE - 12, (10, 2))]
    bad = [shaded(_part(base, rng, defect=c, contrast=25.0)) for c in centres]
    flat, default = train_model(train, highpass_px=0), train_model(train)
    assert default.highpass_px == 4.0
    assert load_model(save_model(tmp_path / "m.npz", default)).highpass_px == 4.0
    assert default.threshold_z < flat.threshold_z or np.median(default.spread) < 0.5 * np.median(flat.spread)
    found_flat = sum(score_output(flat, b).verdict == "defect" for b in bad)
    assert found_flat <= 5  # the shading's spread hides most of them
    for img, (x, y) in zip(bad, centres):
        s = score_output(default, img)
        assert s.verdict == "defect", (x, y)
        assert abs(s.blobs[0].centre_px[0] - x) <= 1.5 and abs(s.blobs[0].centre_px[1] - y) <= 1.5
    assert all(score_output(default, g).verdict == "good" for g in good)


def _uncovered(img: np.ndarray, width: int) -> np.ndarray:
    """The output as the warp writes it where the shot did not cover its right ``width`` columns: 0 there."""
    out = img.copy()
    out[:, SIZE - width:] = 0
    return out


def test_what_the_shot_did_not_cover_is_not_scored_and_does_not_raise_the_threshold(data):
    """A landing error can move a region's view off the frame's edge: the output warp fills that part
    with 0. Scored, it reads as the largest anomaly of the output; it says nothing of the surface."""
    from imgpipe.inspect import imaged

    train, good, bad, centres = data
    support = np.ones((SIZE, SIZE), bool)
    cut = _uncovered(good[0], 12)
    seen = imaged(cut, support)
    assert not seen[:, SIZE - 12:].any() and seen[:, : SIZE - 12 - 2].all()  # the band, widened by 2 px only
    assert imaged(good[0], support).all()
    # A dark pit that reaches 0 is surface, not an uncovered band: it stays scored.
    pit = good[0].copy()
    pit[40:44, 40:44] = 0
    assert imaged(pit, support).all()
    m = train_model(train)
    assert score_output(m, cut).verdict == "good"
    assert score_output(m, pit).verdict == "defect"
    # A defect beside the uncovered band is still found, where it is.
    x, y = centres[0]
    if x < SIZE - 20:
        s = score_output(m, _uncovered(bad[0], 12))
        assert s.verdict == "defect" and abs(s.blobs[0].centre_px[0] - x) <= 1.5
    # Training outputs with such bands, inside the region's mask (train_part gives the mask's weights): the
    # threshold stays the one of fully covered outputs (scored, the bands put it at 25 robust z here).
    w = np.ones((SIZE, SIZE), np.float32)
    cut_train = [_uncovered(t, 10 + 2 * (k % 3)) if k % 4 == 0 else t for k, t in enumerate(train)]
    full, part = train_model(train, weights=w), train_model(cut_train, weights=w)
    assert part.threshold_z == pytest.approx(full.threshold_z, rel=0.15)
    assert all(score_output(part, g).verdict == "good" for g in good[:5])
    assert all(score_output(part, b).verdict == "defect" for b in bad[:5])


def test_too_few_parts_says_how_many_are_needed():
    imgs = [np.full((16, 16), 100, np.uint8)] * 4
    with pytest.raises(ValueError, match=r"^4 good part\(s\) to train on; the model needs at least 5$"):
        train_model(imgs)
    with pytest.raises(ValueError, match="one size"):
        train_model(imgs + [np.zeros((8, 8), np.uint8)])


def test_scores_are_in_threshold_units_and_the_png_scale_is_linear(data):
    train, _, bad, _ = data
    m = train_model(train, normalise_gain=False)
    z = score_map(m, bad[0])
    # one per-pixel score, recomputed by hand at the peak: the output less its shading (a 4 px Gaussian;
    # the support is the whole output here), its distance outside [lo, hi] over the spread, box-averaged
    assert m.support.all() and m.highpass_px == 4.0
    y, x = np.unravel_index(np.argmax(z), z.shape)
    g = bad[0].astype(np.float32)
    g = g - cv2.GaussianBlur(g, (0, 0), 4.0)
    dev = np.maximum(np.maximum(g - m.hi, m.lo - g), 0) / m.spread
    assert z[y, x] == pytest.approx(dev[y - 1:y + 2, x - 1:x + 2].mean() / m.threshold_z, rel=1e-5)
    assert list(anomaly_image(np.array([0.0, 0.5, 1.0, 2.0, 3.98, 4.0, 50.0]))) == [0, 32, 64, 128, 255, 255, 255]
    with pytest.raises(ValueError, match="the model scores 96x96 px outputs"):
        score_map(m, np.zeros((50, 60), np.uint8))


def test_a_saved_model_scores_exactly_as_the_trained_one(data, tmp_path):
    train, _, bad, _ = data
    m = train_model(train, meta={"part": 3, "region": 2, "params": "abc"})
    p = save_model(tmp_path / "region_02.npz", m)
    m2 = load_model(p)
    assert m2.threshold_z == m.threshold_z and m2.meta["params"] == "abc" and m2.channels == "grey" and m2.normalise_gain
    assert np.array_equal(score_map(m, bad[1]), score_map(m2, bad[1]))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    from imgpipe.errors import ConfigError
    with pytest.raises(ConfigError, match="not a readable imgpipe model"):
        load_model(tmp_path / "junk.npz")


# --------------------------------------------------------------------------- metrics


def test_aupro_on_a_case_checked_by_hand():
    # Image A: one truth region of 2 px (scores 0.9, 0.1), normal px 0.5 and 0.0.
    # Image B: one truth region of 1 px (0.8), normal px 0.2 and 0.0. Four normal px in all.
    maps = [np.array([[0.9, 0.1, 0.5, 0.0]]), np.array([[0.2, 0.0, 0.8]])]
    truths = [np.array([[1, 1, 0, 0]]), np.array([[0, 0, 1]])]
    fpr, pro = pro_curve(maps, truths)
    # thresholds 0.9, 0.8, 0.5, 0.2, 0.1, 0.0 -> PRO (mean overlap of the 2 regions), FPR (of 4 normal px)
    assert fpr.tolist() == [0, 0, 0, 0.25, 0.5, 0.5, 1.0]
    assert pro.tolist() == [0, 0.25, 0.75, 0.75, 0.75, 1.0, 1.0]
    # up to 30 % FPR: 0.75 over [0, 0.3] -> 0.225 / 0.3
    assert aupro(maps, truths, max_fpr=0.3) == pytest.approx(0.75)
    # up to 100 %: 0.75 x 0.5 + 1.0 x 0.5
    assert aupro(maps, truths, max_fpr=1.0) == pytest.approx(0.875)
    # a support that drops A's normal 0.5 px: FPR steps by 1/3 and 0.5 is no threshold any more
    sup = [np.array([[True, True, False, True]]), np.ones((1, 3), bool)]
    fpr, pro = pro_curve(maps, truths, sup)
    assert fpr.tolist() == pytest.approx([0, 0, 0, 1 / 3, 1 / 3, 1.0])
    assert aupro(maps, truths, sup, max_fpr=0.3) == pytest.approx(0.75)
    # a perfect detector
    assert aupro([np.array([[1.0, 1.0, 0.0]])], [np.array([[1, 1, 0]])]) == pytest.approx(1.0)


def test_pixel_and_image_auroc_are_sklearns():
    rng = np.random.default_rng(0)
    maps = [rng.random((5, 6)) for _ in range(3)]
    truths = [rng.random((5, 6)) > 0.8 for _ in range(3)]
    sup = [rng.random((5, 6)) > 0.2 for _ in range(3)]
    want = roc_auc_score(np.concatenate([t[s] for t, s in zip(truths, sup)]), np.concatenate([m[s] for m, s in zip(maps, sup)]))
    assert pixel_auroc(maps, truths, sup) == pytest.approx(want)
    assert np.isnan(image_auroc([0.1, 0.2], [False, False]))


def test_detection_and_false_alarms_against_known_truth():
    m1 = np.zeros((20, 20), np.float32)
    m1[5:8, 5:8] = 2.0  # finds defect 1 of part a
    m1[15, 15] = 3.0  # a false alarm
    t1 = np.zeros((20, 20), np.int32)
    t1[6, 6] = 1
    t1[12, 2:6] = 2  # a scratch not found here ...
    m2 = np.zeros((20, 20), np.float32)
    m2[3, 3] = 1.5  # ... but found in another output of the same part (within 2 px of its pixels)
    t2 = np.zeros((20, 20), np.int32)
    t2[3, 5:9] = 2
    m3 = np.zeros((20, 20), np.float32)  # part b: a pit missed
    t3 = np.zeros((20, 20), np.int32)
    t3[10:12, 10:12] = 1
    sup = np.ones((20, 20), bool)
    r = evaluate_maps([m1, m2, m3], [t1, t2, t3], [sup] * 3, [{1: "pit", 2: "scratch"}] * 2 + [{1: "pit"}],
                      ["a", "a", "b"])
    assert (r.defects_visible, r.defects_found, r.false_alarms) == (3, 2, 1)
    assert r.by_kind == {"pit": (1, 2), "scratch": (1, 1)}
    assert r.false_alarms_per_image == pytest.approx(1 / 3)
    assert r.by_size == {"<25 px": (2, 3)} or sum(v for _, v in r.by_size.values()) == 3


# --------------------------------------------------------------------------- the workspace and the CLI


def _write_run(ws: Workspace, part: int, run: str, images: dict[int, np.ndarray], *, params: str = "p1",
               status: Status = Status.OK) -> None:
    d = ws.dataset_dir(part, run)
    d.mkdir(parents=True, exist_ok=True)
    recs = []
    for k, img in images.items():
        cv2.imwrite(str(d / output_name(k)), img)
        recs.append(ShotRecord(file=f"region_{k:02d}.jpg", region=k, status=status, output=output_name(k), params=params,
                               sha256=f"{k:064x}"))
    write_dataset_manifest(d / "manifest.csv", recs)


@pytest.fixture()
def ws(tmp_path, data):
    train, good, bad, centres = data
    w = Workspace(tmp_path / "ws")
    for i in range(6):  # 6 good parts; region 2 has only 3 of them
        imgs = {1: train[i]}
        if i < 3:
            imgs[2] = train[i + 10]
        _write_run(w, 7, f"good{i}", imgs)
    _write_run(w, 7, "test", {1: bad[0], 2: good[0]})
    return w, centres[0]


def _run(*args):
    return CliRunner().invoke(app, list(args), prog_name="imgpipe")


def test_train_then_score_writes_the_contract_files(ws):
    w, (x, y) = ws
    r = _run("inspect", "train", "--part", "7", *[f"good{i}" for i in range(6)], "-w", str(w.root), "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert list(out["trained"]) == ["1"] and out["too_few"] == {"2": 3} and out["needed"] == 5
    model = load_model(w.model_path(7, 1))
    assert model.meta["params"] == "p1" and model.meta["runs"] == [f"good{i}" for i in range(6)]
    assert w.model_path(7, 1) == w.root / "models" / "part_7" / "region_01.npz"
    assert (model.highpass_px, model.tolerance_px) == (4.0, 1)  # the defaults
    r = _run("inspect", "train", "--part", "7", *[f"good{i}" for i in range(6)], "-w", str(w.root), "--shading", "0",
             "--tolerance", "2")
    assert r.exit_code == 0, r.output
    assert (load_model(w.model_path(7, 1)).highpass_px, load_model(w.model_path(7, 1)).tolerance_px) == (0.0, 2)
    r = _run("inspect", "train", "--part", "7", *[f"good{i}" for i in range(6)], "-w", str(w.root))
    assert r.exit_code == 0, r.output

    r = _run("inspect", str(w.dataset_dir(7, "test")), "-w", str(w.root), "--json")
    assert r.exit_code == 1, r.output  # a defect was found
    j = json.loads(r.stdout.strip().splitlines()[-1])
    rows = j["runs"][0]["rows"]
    assert [(row["region"], row["verdict"]) for row in rows] == [(1, "defect"), (2, "unscored")]
    blob = rows[0]["defects"][0]
    assert abs(blob["centre_px"][0] - x) <= 1.5 and abs(blob["centre_px"][1] - y) <= 1.5
    assert blob["centre_mm"] is None and isinstance(blob["area_px"], int) and blob["score"] > 1
    d = w.dataset_dir(7, "test")
    assert read_inspect_csv(d / INSPECT_NAME) == rows
    with open(d / INSPECT_NAME, newline="") as f:
        assert next(csv.reader(f)) == ["region", "file", "score", "verdict", "defects"]
    amap = cv2.imread(str(d / anomaly_name(1)), cv2.IMREAD_UNCHANGED)
    assert amap.dtype == np.uint8 and amap.shape == (SIZE, SIZE)
    assert amap[y, x] > 64 and np.percentile(amap, 50) < 16  # the defect above the threshold (64), the rest low
    assert not (d / anomaly_name(2)).exists()  # unscored: no map

    # `inspect RUN` is `inspect score RUN`; run names work with --part
    r = _run("inspect", "score", "test", "--part", "7", "-w", str(w.root))
    assert r.exit_code == 1, r.output


def test_bad_inputs_are_one_line_each(ws):
    w, _ = ws
    r = _run("inspect", "train", "--part", "7", "good0", "good1", "good2", "-w", str(w.root))
    assert r.exit_code == 2 and "a model needs at least 5" in r.output and "3 good part(s)" in r.output
    assert len(r.output.strip().splitlines()) <= 2 or r.output.count("error:") == 1
    assert _run("inspect", "train", "--part", "7", *[f"good{i}" for i in range(6)], "-w", str(w.root)).exit_code == 0
    # outputs made with other settings (another mask, size or aspect changes the params fingerprint)
    _write_run(w, 7, "other", {1: np.zeros((SIZE, SIZE), np.uint8) + 100}, params="p2")
    r = _run("inspect", "other", "--part", "7", "-w", str(w.root))
    assert r.exit_code == 2 and r.output.count("error:") == 1 and "params p1" in r.output and "retrain" in r.output
    # another output size with the same fingerprint
    _write_run(w, 7, "small", {1: np.zeros((50, 50), np.uint8) + 100})
    r = _run("inspect", "small", "--part", "7", "-w", str(w.root))
    assert r.exit_code == 2 and "96x96 px outputs" in r.output
    # a run with no ok outputs
    _write_run(w, 7, "bad", {1: np.zeros((SIZE, SIZE), np.uint8)}, status=Status.QUARANTINED)
    r = _run("inspect", "bad", "--part", "7", "-w", str(w.root))
    assert r.exit_code == 2 and "no ok outputs to score (1 quarantined)" in r.output
    assert not (w.dataset_dir(7, "bad") / INSPECT_NAME).exists()
    # a name that is no processed run, without --part
    r = _run("inspect", "nosuchrun", "-w", str(w.root))
    assert r.exit_code == 2 and "--part N" in r.output



def test_the_threshold_rule_does_not_grow_with_the_number_of_training_parts():
    """Issue 26: an output's score is the largest of many pixels' scores, so good parts' scores are
    extreme values (Gumbel). The largest of n held-out scores (the old rule) grows as ln n; the
    fitted quantile stays at the same false-alarm rate whatever n."""
    from imgpipe.inspect import gumbel_quantile

    rng = np.random.default_rng(1)
    truth = 5.0 - 0.5 * np.log(-np.log(0.99))  # the 0.99 quantile of Gumbel(5, 0.5)
    rule, largest = {}, {}
    for n in (6, 20, 100):
        x = rng.gumbel(5.0, 0.5, (400, n))
        rule[n] = float(np.mean([gumbel_quantile(r, 0.01) for r in x]))
        largest[n] = float(x.max(axis=1).mean())
        assert abs(rule[n] - truth) < 0.03 * truth, (n, rule[n], truth)
    assert largest[100] > 1.2 * largest[6], largest
    with pytest.raises(ValueError):
        gumbel_quantile([1.0], 0.01)
    with pytest.raises(ValueError):
        gumbel_quantile([1.0, 2.0], 1.0)


def test_train_model_thresholds_at_the_fitted_quantile_of_its_held_out_scores(data):
    train = data[0]
    m = train_model(train)
    assert m.false_alarm_p == 0.01
    assert m.threshold_z == pytest.approx(max(3.0, m.margin * gumbel_quantile(m.held_out_scores, 0.01)))
    loose = train_model(train, false_alarm_p=0.2, min_threshold_z=0.1)
    tight = train_model(train, false_alarm_p=0.001, min_threshold_z=0.1)
    assert loose.threshold_z < tight.threshold_z
    old = train_model(train, false_alarm_p=0.0, min_threshold_z=0.1)  # 0: the largest held-out score
    assert old.threshold_z == pytest.approx(max(old.held_out_scores))
    with pytest.raises(ValueError):
        train_model(train, false_alarm_p=1.5)
