"""The upper body aligned by the silhouettes' row middles rather than their boxes."""

from __future__ import annotations

import dataclasses

import numpy as np

from gbdb import imageio, synth
from gbdb.features import extract_features
from gbdb.matching.centres import CENTRE_BAND, at_rows, row_centres
from gbdb.matching.match import Exemplar, whole_body_map
from gbdb.matching.query import prepare_query
from gbdb.params import DEFAULT
from gbdb.skeleton import load_template

SKELETON = load_template("default14")


def test_row_centres_are_the_middle_of_each_band_of_rows():
    mask = np.zeros((100, 60), bool)
    mask[10:30, 20:30] = True  # a head: columns 20-29, middle 25
    mask[30:90, 10:50] = True  # a body: middle 30
    centres = row_centres(mask, height=80.0)
    band = round(CENTRE_BAND * 80)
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
    box = imageio.mask_bbox(figure.mask)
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


def test_the_head_follows_the_silhouette_when_a_leg_widens_the_box():
    """A leg reaching far back widens the query's box on one side only: carried by the boxes
    the exemplar's head lands off the query's, carried about the rows' middles it lands on
    it. Below the upper body nothing changes."""
    standing = synth.Pose(left_thigh=0.1, right_thigh=-0.1, view=0.8)
    striding = dataclasses.replace(standing, right_thigh=-0.9, right_shin=-0.3)
    ex_fig = synth.render_figure(standing, rng=1, height=200)
    q_fig = synth.render_figure(striding, rng=1, height=200)
    exemplar = exemplar_of(ex_fig)
    query = prepare_query(q_fig.image, mask=q_fig.mask)
    assert query.bbox[2] > exemplar.box[2] * 1.3, "the stride widens the query's box"
    head, ankle = SKELETON.joint_index("head"), SKELETON.joint_index("left_ankle")
    none = np.zeros((0, 2))
    by_rows = whole_body_map(exemplar, query, none, none)(exemplar.joints)
    box_only = dataclasses.replace(
        DEFAULT, match=dataclasses.replace(DEFAULT.match, upper_body_centred=0.0)
    )
    by_box = whole_body_map(exemplar, query, none, none, box_only)(exemplar.joints)
    err_rows = np.linalg.norm(by_rows[head] - q_fig.joints[head])
    err_box = np.linalg.norm(by_box[head] - q_fig.joints[head])
    assert err_rows < 3.0 < err_box - 3.0, (err_rows, err_box)
    np.testing.assert_allclose(by_rows[ankle], by_box[ankle])
    # the vertical is the boxes' in both
    np.testing.assert_allclose(by_rows[:, 1], by_box[:, 1])
