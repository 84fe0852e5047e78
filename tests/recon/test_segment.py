"""The segmentation fallback (recon.segment): its two background models against analytic
and brute-force references, and GrabCut seeded by them on scenes where the box seed fails."""

import numpy as np
import pytest

from recon.segment import (centred_box, fit_smooth_backdrop, frame_colour_distance, grabcut_mask, noise_sigma,
                          segment_person)
from recon.errors import InputError


def _figure(h, w, cx=0.5):
    """(H, W) bool: a thin side-view-like figure (body, head, a striding leg, an arm)."""
    yy, xx = (np.mgrid[0:h, 0:w] + 0.5) / np.array([h, w])[:, None, None]
    body = ((xx - cx) / 0.06) ** 2 + ((yy - 0.45) / 0.3) ** 2 < 1
    head = ((xx - cx) / 0.04) ** 2 + ((yy - 0.1) / 0.05) ** 2 < 1
    leg = (np.abs(xx - cx - 0.3 * (yy - 0.7)) < 0.025) & (yy > 0.6) & (yy < 0.92)
    arm = (np.abs(yy - 0.35 - 0.2 * (xx - cx)) < 0.02) & (xx > cx) & (xx < cx + 0.2)
    return body | head | leg | arm


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_smooth_backdrop_is_exact_for_a_bilinear_gradient_behind_a_figure():
    """Hat splines reproduce bilinear functions; the robust fit must ignore the figure
    (a fifth of the image, far from the backdrop's colours) and fill in behind it."""
    h, w = 120, 100
    yy, xx = np.mgrid[0:h, 0:w] / np.array([h - 1, w - 1])[:, None, None]
    backdrop = np.stack([0.2 + 0.5 * xx, 0.6 - 0.3 * yy, 0.3 + 0.2 * xx * yy], -1)
    fig = _figure(h, w)
    img = np.where(fig[..., None], [0.95, 0.1, 0.9], backdrop).astype(np.float32)
    fit = fit_smooth_backdrop(img)
    err = np.linalg.norm(fit - backdrop, axis=2)
    # the fit sees the image area-averaged to 64², so the figure's rim blurs into a few samples
    assert np.median(err[~fig]) < 0.005 and err[~fig].max() < 0.05
    assert np.median(err[fig]) < 0.01  # behind the figure: the backdrop, not the figure's colour
    plain = fit_smooth_backdrop(backdrop.astype(np.float32))  # no outliers at all
    np.testing.assert_allclose(plain, backdrop, atol=0.02)


def test_frame_colour_distance_matches_brute_force():
    rng = np.random.default_rng(3)
    h, w = 30, 40
    img = rng.uniform(0, 1, (h, w, 3)).astype(np.float32)
    frame = ~centred_box((h, w), 0.8)
    k = 7
    got = frame_colour_distance(img, frame, samples=10_000, neighbours=k, max_side=100)
    colours = img[frame]
    d = np.linalg.norm(img.reshape(-1, 1, 3) - colours[None], axis=2)  # every pixel to every frame colour
    want = np.sort(d, axis=1)[:, k - 1].reshape(h, w)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_a_few_frame_pixels_of_the_person_do_not_make_its_colour_background():
    """A foot reaching the frame: 40 frame pixels of the person's colour, 60 neighbours."""
    h, w = 100, 100
    img = np.full((h, w, 3), [0.1, 0.3, 0.6], np.float32)
    img[::8, :, :] = [0.8, 0.8, 0.2]  # thin stripes, so the frame has two colours
    img[40:99, 45:55] = [0.9, 0.3, 0.3]  # the person, down into the frame (rows 95-98)
    frame = ~centred_box((h, w), 0.9)
    assert (frame & (img[..., 1] == np.float32(0.3)) & (img[..., 0] > 0.85)).sum() == 40
    dist = frame_colour_distance(img, frame, neighbours=60)
    assert dist[60, 50] > 0.3 and dist[3, 3] < 1e-6 and dist[8, 3] < 1e-6


def test_noise_sigma_sees_noise_not_gradients_or_stripes():
    rng = np.random.default_rng(0)
    h, w = 80, 80
    yy, xx = np.mgrid[0:h, 0:w] / 80
    clean = np.stack([xx, yy, (np.floor(xx * 4) % 2)], -1).astype(np.float32)  # stripes 20 px wide
    everywhere = np.ones((h, w), bool)
    assert noise_sigma(clean, everywhere) < 0.02
    noisy = clean + rng.normal(0, 0.05, clean.shape).astype(np.float32)
    assert noise_sigma(noisy, everywhere) == pytest.approx(0.05, rel=0.15)


def _blob_scene(h=160, w=160):
    """A thin figure dressed partly in the colour of two soft blobs of its backdrop: box-
    seeded GrabCut learns the blobs as foreground (the failure of docs/PIFU.md "Stage 9")."""
    fig = _figure(h, w)
    yy, xx = (np.mgrid[0:h, 0:w] + 0.5) / np.array([h, w])[:, None, None]
    base, other, skin = np.array([0.2, 0.35, 0.7]), np.array([0.3, 0.8, 0.75]), np.array([0.9, 0.7, 0.55])
    blobs = sum(np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 0.08 ** 2)) for cx, cy in ((0.72, 0.4), (0.28, 0.65)))
    blobs = np.clip(blobs / blobs.max(), 0, 1)[..., None]
    backdrop = base * (1 - blobs) + other * blobs
    checks = ((np.floor(xx * 40) + np.floor(yy * 40)) % 2)[..., None] > 0
    img = np.where(fig[..., None], np.where(checks, other, skin), backdrop).astype(np.float32)
    return img, fig


def test_backdrop_seed_keeps_the_blobs_of_a_gradient_backdrop_out():
    img, fig = _blob_scene()
    seg = segment_person(img)
    assert seg.seed == "smooth backdrop" and seg.backdrop_explained > 0.99 and seg.threshold == 0.06
    assert _iou(seg.mask, fig) > 0.95
    from recon.segment import _centred_rect, _grabcut

    box = _grabcut(img, None, _centred_rect(img.shape[:2], 0.9), 5)  # GrabCut from the box alone
    assert _iou(box, fig) < 0.5  # the scene reproduces the failure the backdrop seed avoids
    assert (grabcut_mask(img) == seg.mask).all()
    # with sensor noise the threshold rises with it (4.5 sigmas) and the seed still holds
    noisy = np.clip(img + np.random.default_rng(1).normal(0, 0.03, img.shape), 0, 1).astype(np.float32)
    seg = segment_person(noisy)
    assert seg.seed == "smooth backdrop" and seg.threshold == pytest.approx(4.5 * 0.03, rel=0.15)
    assert _iou(seg.mask, fig) > 0.95


def test_frame_colour_seed_on_a_striped_backdrop():
    h, w = 160, 160
    fig = _figure(h, w)
    yy, xx = (np.mgrid[0:h, 0:w] + 0.5) / np.array([h, w])[:, None, None]
    stripes = (np.sin(2 * np.pi * 9 * (0.6 * xx + 0.8 * yy)) > 0)[..., None]
    backdrop = np.where(stripes, [0.85, 0.75, 0.2], [0.5, 0.1, 0.4])
    img = np.where(fig[..., None], [0.2, 0.6, 0.9], backdrop).astype(np.float32)
    seg = segment_person(img)
    assert seg.seed == "frame colours" and seg.backdrop_explained < 0.9
    assert _iou(seg.mask, fig) > 0.95


def test_nothing_to_segment_and_bad_arguments():
    flat = np.full((50, 40, 3), 0.4, np.float32)
    assert not segment_person(flat).mask.any()  # load_subject then says "no person found"
    with pytest.raises(InputError, match=r"expected an \(H, W, 3\) image, got shape \(50, 40\)"):
        segment_person(flat[..., 0])
    with pytest.raises(InputError, match=r"box_fraction must lie in \(0, 1\)"):
        segment_person(flat, box_fraction=1.0)


def test_only_sharp_rimmed_regions_seed_the_foreground():
    """A person meets its backdrop in a step; a small soft blob of the backdrop, which the
    8-knot spline cannot follow, fades out: it must not seed the foreground."""
    from recon.segment import keep_sharp_seeds

    h, w = 160, 160
    yy, xx = np.mgrid[0:h, 0:w]
    fig = _figure(h, w)
    blob = 0.5 * np.exp(-((xx - 130) ** 2 + (yy - 120) ** 2) / (2 * 12.0 ** 2))
    img = (np.array([0.3, 0.4, 0.5]) + blob[..., None] * np.array([1.0, 0.8, 0.2])).astype(np.float32)
    img[fig] = [0.9, 0.2, 0.1]
    stands_out = np.linalg.norm(img - np.array([0.3, 0.4, 0.5], np.float32), axis=2) > 0.06
    soft = stands_out & (np.hypot(xx - 130, yy - 120) < 35)
    assert soft.sum() > 100 and not (soft & fig).any()  # the blob stands out, apart from the figure
    kept = keep_sharp_seeds(stands_out, img, 0.06)
    assert (kept == (stands_out & ~soft)).all()
    seg = segment_person(img)
    assert not (seg.mask & soft).any() and _iou(seg.mask, fig) > 0.95
    alone = soft & ~fig
    assert (keep_sharp_seeds(alone, img, 0.06) == alone).all()  # a single region is kept as it is
