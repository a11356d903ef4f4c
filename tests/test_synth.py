"""Synthetic figures: shapes, determinism and the exactness of their ground truth."""

import numpy as np
import pytest

from gbdb import synth
from gbdb.errors import InputError
from gbdb.skeleton import load_template

TEMPLATE = load_template("default14")
PHASES = [0.0, 0.13, 0.37, 0.5, 0.81]


def _inside(mask: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Whether each point's pixel (x, y in pixel-corner coordinates) is set in ``mask``."""
    cols, rows = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
    return mask[rows, cols]


@pytest.fixture(scope="module")
def figures() -> list[synth.Figure]:
    out = [synth.render_figure(synth.walking_pose(p), rng=i) for i, p in enumerate(PHASES)]
    out += [
        synth.render_figure(synth.random_pose(seed), rng=seed, background="plain")
        for seed in range(20)
    ]
    return out


def test_shapes_and_dtypes(figures):
    for f in figures:
        assert f.image.shape == (320, 240, 3) and f.image.dtype == np.uint8
        assert f.mask.shape == (320, 240) and f.mask.dtype == bool
        assert f.joints.shape == (14, 2) and f.joints.dtype == np.float64
        assert f.skeleton == "default14"
        assert tuple(f.part_masks) == TEMPLATE.part_names
        for m in f.part_masks.values():
            assert m.shape == (320, 240) and m.dtype == bool and m.any()


def test_image_size_is_height_then_width():
    f = synth.render_figure(image_size=(300, 400), rng=0)
    assert f.image.shape == (300, 400, 3)
    # The hip centre defaults to the image centre.
    hips = (f.joints[8] + f.joints[11]) / 2
    np.testing.assert_allclose(hips, [200.0, 150.0])


def test_deterministic_given_rng():
    a = synth.render_figure(synth.random_pose(3), rng=11)
    b = synth.render_figure(synth.random_pose(3), rng=11)
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.joints, b.joints)
    c = synth.render_figure(synth.random_pose(3), rng=12)
    assert not np.array_equal(a.image, c.image)
    walkers = [synth.make_walkers(4, rng=5) for _ in range(2)]
    for x, y in zip(*walkers, strict=True):
        np.testing.assert_array_equal(x.image, y.image)


def test_joints_inside_mask_and_image(figures):
    for f in figures:
        h, w = f.mask.shape
        assert np.all((f.joints >= 0) & (f.joints < [w, h]))
        assert _inside(f.mask, f.joints).all()


def test_joints_inside_their_parts(figures):
    for f in figures:
        for part in TEMPLATE.parts:
            if part.name == "torso":
                continue  # the torso's shoulders and hips lie on its outline, inside a limb
            idx = [TEMPLATE.joint_index(j) for j in part.joints]
            assert _inside(f.part_masks[part.name], f.joints[idx]).all(), part.name


def test_part_masks_cover_the_silhouette_exactly(figures):
    for f in figures:
        union = np.zeros_like(f.mask)
        for m in f.part_masks.values():
            assert not (m & ~f.mask).any()
            union |= m
        np.testing.assert_array_equal(union, f.mask)


def test_bbox_is_the_silhouette_box(figures):
    for f in figures:
        x, y, w, h = f.bbox
        ys, xs = np.nonzero(f.mask)
        assert (x, y, x + w, y + h) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)


def test_height_is_respected():
    f = synth.render_figure(synth.Pose(), background="plain", rng=0)
    # Upright with limbs hanging: crown to sole is the height, within the foot's thickness.
    assert abs(f.bbox[3] - 200.0) < 10.0


def test_walking_cycle_is_periodic():
    for p in (0.0, 0.2, 0.71):
        a, b = synth.walking_pose(p), synth.walking_pose(p + 1.0)
        ja = synth.figure_joints(a, height=200.0)
        jb = synth.figure_joints(b, height=200.0)
        np.testing.assert_allclose(ja, jb, atol=1e-9)
    # Half a cycle later the legs have swapped roles.
    a, b = synth.walking_pose(0.1), synth.walking_pose(0.6)
    assert a.left_thigh == pytest.approx(b.right_thigh)
    assert a.left_shin == pytest.approx(b.right_shin)


def test_walking_legs_alternate_and_knees_bend_backward():
    poses = [synth.walking_pose(p) for p in np.linspace(0, 1, 24, endpoint=False)]
    left = np.array([p.left_thigh for p in poses])
    right = np.array([p.right_thigh for p in poses])
    assert np.corrcoef(left, right)[0, 1] < -0.9
    assert all(p.left_shin <= 0 and p.right_shin <= 0 for p in poses)


def test_facing_mirrors_the_figure():
    right = synth.figure_joints(synth.walking_pose(0.3, facing=1), center=(0.0, 0.0))
    left = synth.figure_joints(synth.walking_pose(0.3, facing=-1), center=(0.0, 0.0))
    np.testing.assert_allclose(left, right * [-1.0, 1.0], atol=1e-9)


def test_invert_changes_the_figure_only():
    for background in ("clutter", "plain"):
        kwargs = dict(pose=synth.walking_pose(0.4), background=background, rng=7)
        a = synth.render_figure(**kwargs)
        b = synth.render_figure(invert=True, **kwargs)
        np.testing.assert_array_equal(a.mask, b.mask)
        np.testing.assert_array_equal(a.joints, b.joints)
        np.testing.assert_array_equal(a.image[~a.mask], b.image[~b.mask])
        luma = np.array([0.299, 0.587, 0.114])
        ya, yb = a.image[a.mask] @ luma, b.image[b.mask] @ luma
        # Dark clothes turn light.
        assert yb.mean() > ya.mean() + 40


def test_plain_background_is_flat():
    f = synth.render_figure(background="plain", rng=1)
    bg = f.image[~f.mask]
    assert np.all(bg == bg[0])


def test_body_colour_is_used():
    f = synth.render_figure(body_colour=(200, 30, 30), background="plain", rng=2)
    body = f.image[f.mask].astype(float).mean(axis=0)
    assert body[0] > body[1] + 80 and body[0] > body[2] + 80


def test_limb_width_scale_thickens_limbs():
    thin = synth.render_figure(limb_width_scale=0.7, rng=0)
    thick = synth.render_figure(limb_width_scale=1.4, rng=0)
    assert thick.part_masks["left_thigh"].sum() > 1.5 * thin.part_masks["left_thigh"].sum()


def test_make_walkers_spreads_phases():
    walkers = synth.make_walkers(6, rng=3, background="plain")
    assert len(walkers) == 6
    thighs = np.array([w.pose.left_thigh for w in walkers])
    assert thighs.max() - thighs.min() > 0.5
    heights = {round(w.bbox[3]) for w in walkers}
    assert len(heights) > 1


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(background="stripes"),
        dict(height=0.0),
        dict(image_size=(0, 10)),
        dict(center=(-1000.0, -1000.0)),
        dict(limb_width_scale=-1.0),
    ],
)
def test_bad_input_raises(kwargs):
    with pytest.raises(InputError):
        synth.render_figure(rng=0, **kwargs)


def test_bad_pose_raises():
    with pytest.raises(InputError):
        synth.Pose(facing=0)
    with pytest.raises(InputError):
        synth.Pose(view=2.0)
    with pytest.raises(InputError):
        synth.Pose(torso=float("nan"))
    with pytest.raises(InputError):
        synth.make_walkers(2, pose=synth.Pose())
