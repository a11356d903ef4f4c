"""The upper body aligned by the silhouettes' row middles rather than their boxes."""

from __future__ import annotations

import dataclasses

import numpy as np

from gbdb import synth
from gbdb.features import extract_features
from gbdb.matching.centres import at_rows, centre_upper_body, row_centres
from gbdb.matching.match import Exemplar, whole_body_map
from gbdb.matching.retrieve import mirror_exemplar
from gbdb.params import DEFAULT, override
from gbdb.pipeline import prepare_query
from gbdb.silhouette import mask_bbox
from gbdb.skeleton import load_template

SKELETON = load_template("default14")


def test_row_centres_are_the_middle_of_each_band_of_rows():
    mask = np.zeros((100, 60), bool)
    mask[10:30, 20:30] = True  # a head: columns 20-29, middle 25
    mask[30:90, 10:50] = True  # a body: middle 30
    centres = row_centres(mask, height=80.0)
    band = round(DEFAULT.match.transfer.centre_band * 80)
    assert centres[15] == 25.0
    assert centres[60] == 30.0
    # within a band of the head's bottom both shapes count, in proportion to their pixels
    assert 25.0 < centres[29] < 30.0
    # rows whose band holds no pixel have no middle
    assert np.isnan(centres[10 - band - 1]) and np.isfinite(centres[10 - band])
    # looked up by the row an image height falls in; off the image or unknown is NaN
    looked_up = at_rows(centres, np.array([15.7, -1.0, 100.0, np.nan]))
    assert looked_up[0] == 25.0 and np.isnan(looked_up[1:]).all()


def exemplar_of(figure: synth.Figure) -> Exemplar:
    box = mask_bbox(figure.mask)
    return Exemplar(
        id=1,
        skeleton=SKELETON,
        joints=figure.joints.copy(),
        features=extract_features(figure.image, figure.mask, role="exemplar", rng=0),
        point_parts=np.zeros(0, np.int8),
        height=figure.bbox[3],
        box=box,
        centres=row_centres(figure.mask, box[3]),
    )


def test_a_mask_shorter_than_the_band_keeps_its_length():
    mask = np.zeros((5, 8), bool)
    mask[1:4, 2:4] = True
    centres = row_centres(mask, height=400.0)
    assert centres.shape == (5,)
    np.testing.assert_allclose(centres, 3.0)


def test_the_upper_body_follows_the_silhouette_when_a_leg_widens_the_box():
    """A leg reaching far back widens the query's box on one side only. Carried by the boxes
    the exemplar's head and shoulders land off the query's; carried about the rows' middles,
    at the vertical scale, they land on them, also when the two people differ in size.
    Below the blend nothing changes."""
    standing = synth.Pose(left_thigh=0.1, right_thigh=-0.1, view=0.8)
    striding = dataclasses.replace(standing, right_thigh=-0.9, right_shin=-0.3)
    ex_fig = synth.render_figure(standing, rng=1, height=200)
    q_fig = synth.render_figure(striding, rng=1, height=170)
    exemplar = exemplar_of(ex_fig)
    query = prepare_query(q_fig.image, mask=q_fig.mask, params=DEFAULT)
    assert query.bbox[2] > exemplar.box[2] * 1.3, "the stride widens the query's box"
    upper_body = [
        SKELETON.joint_index(n) for n in ("head", "neck", "left_shoulder", "right_shoulder")
    ]
    lower_body = [SKELETON.joint_index(n) for n in ("left_wrist", "left_knee", "right_ankle")]
    none = np.zeros((0, 2))
    by_rows = whole_body_map(exemplar, query, none, none)(exemplar.joints)
    box_only = override(DEFAULT, match__transfer__upper_body_centred=0.0)
    by_box = whole_body_map(exemplar, query, none, none, box_only)(exemplar.joints)
    err_rows = np.linalg.norm(by_rows[upper_body] - q_fig.joints[upper_body], axis=1)
    err_box = np.linalg.norm(by_box[upper_body] - q_fig.joints[upper_body], axis=1)
    assert err_rows.max() < 1.5, err_rows
    assert err_box.min() > 8.0, err_box
    np.testing.assert_allclose(by_rows[lower_body], by_box[lower_body])
    # the vertical is the boxes' in both
    np.testing.assert_allclose(by_rows[:, 1], by_box[:, 1])


def test_the_blend_runs_over_a_twentieth_of_the_height_about_the_setting():
    box = (0.0, 0.0, 10.0, 100.0)
    e_centres = np.full(100, 5.0)
    q_centres = np.full(100, 25.0)
    ys = np.array([30.0, 35.0, 40.0, 60.0, np.nan])
    xy = np.stack([np.full(len(ys), 7.0), ys], axis=1)
    by_box = np.stack([np.full(len(ys), 50.0), ys], axis=1)
    out = centre_upper_body(xy, by_box, box, e_centres, q_centres, scale=2.0, upper=0.35)
    # fully about the rows' middle (25 + 2 * 2) above the ramp, halfway in its middle, the
    # box's below it and where the point is unknown
    np.testing.assert_allclose(out[:, 0], [29.0, 39.5, 50.0, 50.0, 50.0])
    np.testing.assert_allclose(out[:, 1], by_box[:, 1])
    off = centre_upper_body(xy, by_box, box, e_centres, q_centres, scale=2.0, upper=0.0)
    np.testing.assert_allclose(off, by_box)


def test_a_mirrored_exemplar_carries_mirrored_row_middles():
    fig = synth.render_figure(synth.Pose(left_thigh=0.3, right_thigh=-0.5, view=0.8), rng=2)
    plain = exemplar_of(fig)
    plain = dataclasses.replace(plain, image_size=fig.mask.shape)
    mirrored = mirror_exemplar(plain, fig.mask.shape[1])
    expected = row_centres(fig.mask[:, ::-1], plain.box[3])
    np.testing.assert_allclose(mirrored.centres, expected, equal_nan=True)
