"""The label page driven in Chromium: each edit checked on the page and, after saving, in the
database, so that a key that does nothing fails its own assertion."""

from __future__ import annotations

import pytest
from label_support import build_template, chromium, copy_library, fake_suggest, running

from gbdb import imageio, pipeline
from gbdb.errors import InputError

pytestmark = [pytest.mark.browser, pytest.mark.slow]  # 29 s: Chromium and 12 pages

SCREENSHOT = "/tmp/gbdb-label.png"
VIEWPORT = {"width": 1280, "height": 800}
NAMES = (
    "head neck left_shoulder left_elbow left_wrist right_shoulder right_elbow right_wrist "
    "left_hip left_knee left_ankle right_hip right_knee right_ankle"
).split()
PAIRS = [("left_" + s, "right_" + s) for s in "shoulder elbow wrist hip knee ankle".split()]


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    root = tmp_path_factory.mktemp("label-browser") / "db"
    return root, build_template(root, n=3, labelled=(1,))


@pytest.fixture
def lib_figs(template, tmp_path):
    root, figs = template
    lib = copy_library(root, tmp_path / "db")
    yield lib, figs
    lib.db.dispose()


@pytest.fixture
def page_on(browser):
    """Open the page of a running server; pages, contexts and their errors are checked after."""
    opened = []

    def open_page(server, exemplar_id=1):
        context = browser.new_context(viewport=VIEWPORT)
        page = context.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        opened.append((context, errors))
        page.goto(f"{server.token_url}#{exemplar_id}")  # the page opens the exemplar in the hash
        page.wait_for_selector(f"body[data-loaded='{exemplar_id}']", timeout=10_000)
        return page

    yield open_page
    for context, errors in opened:
        context.close()
        assert errors == [], errors


def snap(page) -> dict:
    return page.evaluate("gbdbLabel.snapshot()")


def client_xy(page, x, y):
    p = page.evaluate("([x, y]) => gbdbLabel.imageToClient(x, y)", [float(x), float(y)])
    return p["x"], p["y"]


def click_image(page, x, y):
    page.mouse.click(*client_xy(page, x, y))


def save(page):
    page.keyboard.press("s")
    page.wait_for_function("() => !gbdbLabel.snapshot().dirty && !document.body.dataset.busy")


def page_xy(page, name):
    j = snap(page)["joints"][name]
    return j["x"], j["y"]


def db_joints(lib, exemplar_id) -> dict:
    return {j.name: j for j in lib.get(exemplar_id).joints}


def test_click_toggle_mirror_undo_paint_and_save(lib_figs, page_on):
    lib, figs = lib_figs
    fig = figs[0]
    with running(lib, suggest=lambda library, i: None) as server:
        page = page_on(server)
        s = snap(page)
        assert s["id"] == 1 and s["current"] == "head" and not s["dirty"]
        assert all(v is None for v in s["joints"].values())
        assert page.locator("#position").inner_text() == "Exemplar 1 of 3 · id 1"
        assert page.locator("#progress").inner_text() == "1 of 3 labelled"
        assert page.locator("#dirty").is_hidden()

        # Click the joints in template order: each lands where clicked and the next is current.
        for k, name in enumerate(NAMES):
            x, y = fig.joints[k]
            click_image(page, x, y)
            s = snap(page)
            assert s["joints"][name]["visibility"] == "visible"
            assert s["joints"][name]["x"] == pytest.approx(x, abs=0.6)
            assert s["joints"][name]["y"] == pytest.approx(y, abs=0.6)
            assert s["current"] == (NAMES[k + 1] if k + 1 < len(NAMES) else name)
        assert s["dirty"] and page.locator("#dirty").is_visible()
        assert (
            page.locator("li[data-joint='left_knee']").get_attribute("data-visibility") == "visible"
        )
        save(page)
        stored = db_joints(lib, 1)
        assert list(stored) == NAMES
        for k, name in enumerate(NAMES):
            assert (stored[name].x, stored[name].y) == pytest.approx(tuple(fig.joints[k]), abs=0.6)
        assert lib.get(1).version == 2
        assert page.locator("#progress").inner_text() == "2 of 3 labelled"

        # v: the current joint cycles visible -> occluded.
        page.locator("li[data-joint='left_knee']").click()
        assert snap(page)["current"] == "left_knee"
        page.keyboard.press("v")
        assert snap(page)["joints"]["left_knee"]["visibility"] == "occluded"
        assert (
            page.locator("li[data-joint='left_knee']").get_attribute("data-visibility")
            == "occluded"
        )
        save(page)
        assert db_joints(lib, 1)["left_knee"].visibility == "occluded"

        # m: left and right swap, positions and visibilities alike.
        before = snap(page)["joints"]
        page.keyboard.press("m")
        after = snap(page)["joints"]
        for a, b in PAIRS:
            assert after[a] == before[b] and after[b] == before[a]
        assert after["head"] == before["head"]
        assert after["right_knee"]["visibility"] == "occluded"
        save(page)
        stored = db_joints(lib, 1)
        assert stored["right_knee"].visibility == "occluded"
        assert stored["left_elbow"].x == pytest.approx(before["right_elbow"]["x"])

        # Drag a placed joint to move it.
        hx, hy = page_xy(page, "head")
        page.mouse.move(*client_xy(page, hx, hy))
        page.mouse.down()
        page.mouse.move(*client_xy(page, hx + 6, hy + 4), steps=4)
        page.mouse.up()
        assert page_xy(page, "head") == pytest.approx((hx + 6, hy + 4), abs=0.6)

        # z: undo puts the head back; shift+z does the move again; undo again and save.
        page.keyboard.press("z")
        assert page_xy(page, "head") == pytest.approx((hx, hy))
        page.keyboard.press("Shift+Z")
        assert page_xy(page, "head") == pytest.approx((hx + 6, hy + 4), abs=0.6)
        page.keyboard.press("z")
        assert page_xy(page, "head") == pytest.approx((hx, hy))
        # One more undo reverts the mirror itself.
        page.keyboard.press("z")
        assert snap(page)["joints"] == before
        save(page)
        stored = db_joints(lib, 1)
        assert stored["left_knee"].visibility == "occluded"
        assert stored["head"].x == pytest.approx(hx)
        assert stored["left_elbow"].x == pytest.approx(before["left_elbow"]["x"])

        # Paint a stroke on the left thigh, outside its default mask, then save.
        page.locator("li[data-part='left_thigh']").click()
        assert snap(page)["tool"] == "brush" and snap(page)["part"] == "left_thigh"
        pixels_before = snap(page)["maskPixels"]["left_thigh"]
        page.mouse.move(*client_xy(page, 20, 20))
        page.mouse.down()
        page.mouse.move(*client_xy(page, 60, 20), steps=8)
        page.mouse.up()
        s = snap(page)
        assert s["maskStates"]["left_thigh"] == "painted" and s["dirty"]
        assert s["maskPixels"]["left_thigh"] > pixels_before + 300
        assert page.locator("li[data-part='left_thigh']").get_attribute("data-state") == "painted"
        page.wait_for_timeout(100)
        page.screenshot(path=SCREENSHOT)
        save(page)
        info = lib.get(1)
        assert info.edited_parts == ["left_thigh"]
        thigh = pipeline.part_masks(lib, info)["left_thigh"]
        assert thigh[20, 25:55].all() and not thigh[40, 25:55].any()
        assert thigh.sum() == s["maskPixels"]["left_thigh"]

        # The eraser takes pixels away again, and reset returns the part to its default.
        page.keyboard.press("e")
        page.mouse.move(*client_xy(page, 20, 20))
        page.mouse.down()
        page.mouse.move(*client_xy(page, 60, 20), steps=8)
        page.mouse.up()
        assert snap(page)["maskPixels"]["left_thigh"] < s["maskPixels"]["left_thigh"] - 300
        page.locator("li[data-part='left_thigh'] .reset").click()
        page.wait_for_function("() => gbdbLabel.snapshot().maskStates.left_thigh === 'default'")
        save(page)
        assert lib.get(1).edited_parts == []


def test_mirror_moves_edited_masks_to_the_other_side(lib_figs, page_on):
    lib, figs = lib_figs
    with running(lib, suggest=lambda library, i: None) as server:
        page = page_on(server, 2)  # the labelled walker
        # The masks the page decoded are the library's, pixel for pixel in count.
        want = {p: int(m.sum()) for p, m in pipeline.part_masks(lib, lib.get(2)).items()}
        assert snap(page)["maskPixels"] == want and min(want.values()) > 100
        page.locator("li[data-part='left_thigh']").click()
        page.mouse.move(*client_xy(page, 10, 300))
        page.mouse.down()
        page.mouse.move(*client_xy(page, 40, 300), steps=6)
        page.mouse.up()
        painted = snap(page)["maskPixels"]["left_thigh"]
        right_default = snap(page)["maskPixels"]["right_thigh"]
        page.keyboard.press("m")
        s = snap(page)
        assert s["maskStates"]["right_thigh"] == "painted"
        assert s["maskStates"]["left_thigh"] == "default"
        assert s["maskPixels"]["right_thigh"] == painted
        # The left thigh follows the (mirrored) joints again once the server has answered.
        page.wait_for_function(
            f"() => gbdbLabel.snapshot().maskPixels.left_thigh === {right_default}"
        )
        save(page)
        info = lib.get(2)
        assert info.edited_parts == ["right_thigh"]
        assert pipeline.part_masks(lib, info)["right_thigh"][300, 15:35].all()


def test_v_on_a_joint_not_placed_marks_it_absent_and_moves_on(lib_figs, page_on):
    lib, figs = lib_figs
    with running(lib, suggest=lambda library, i: None) as server:
        page = page_on(server, 1)
        page.keyboard.press("v")
        s = snap(page)
        assert s["joints"]["head"] == {"visibility": "absent", "x": None, "y": None}
        assert s["current"] == "neck"
        click_image(page, *figs[0].joints[1])
        save(page)
        assert [j.to_dict() for j in lib.get(1).joints] == [
            {"name": "head", "visibility": "absent"},
            {
                "name": "neck",
                "visibility": "visible",
                "x": pytest.approx(figs[0].joints[1, 0], abs=0.6),
                "y": pytest.approx(figs[0].joints[1, 1], abs=0.6),
            },
        ]


def test_stale_save_offers_overwrite_and_reload(lib_figs, page_on):
    lib, figs = lib_figs
    with running(lib, suggest=lambda library, i: None) as server:
        page = page_on(server, 1)
        click_image(page, *figs[0].joints[0])
        # Someone else saves exemplar 1 meanwhile.
        pipeline.set_labels(lib, 1, joints=[], expected_version=1)
        assert lib.get(1).version == 2
        page.keyboard.press("s")
        page.wait_for_selector("#conflict[open]")
        assert "someone else" in page.locator("#conflict-text").inner_text()
        assert snap(page)["dirty"]
        page.locator("#conflict-overwrite").click()
        page.wait_for_function("() => !gbdbLabel.snapshot().dirty")
        assert lib.get(1).version == 3 and [j.name for j in lib.get(1).joints] == ["head"]

        click_image(page, *figs[0].joints[1])
        pipeline.set_labels(lib, 1, joints=[], expected_version=3)
        page.keyboard.press("s")
        page.wait_for_selector("#conflict[open]")
        page.locator("#conflict-reload").click()
        page.wait_for_function("() => gbdbLabel.snapshot() && gbdbLabel.snapshot().version === 4")
        s = snap(page)
        assert not s["dirty"] and all(v is None for v in s["joints"].values())
        assert lib.get(1).joints == []


def test_two_pages_on_one_exemplar_nobody_loses_work_silently(lib_figs, page_on):
    lib, figs = lib_figs
    head = figs[0].joints[0]
    with running(lib, suggest=lambda library, i: None) as server:
        first = page_on(server, 1)
        second = page_on(server, 1)
        click_image(first, *head)
        save(first)
        assert lib.get(1).version == 2
        click_image(second, head[0] + 10, head[1] + 10)
        second.keyboard.press("s")
        second.wait_for_selector("#conflict[open]")
        # The first page's save is intact while the second decides.
        assert db_joints(lib, 1)["head"].x == pytest.approx(head[0], abs=0.6)
        second.locator("#conflict-reload").click()
        second.wait_for_function("() => gbdbLabel.snapshot().version === 2")
        s = snap(second)
        assert not s["dirty"] and s["joints"]["head"]["x"] == pytest.approx(head[0], abs=0.6)
        assert lib.get(1).version == 2


def test_suggestion_is_shown_accepted_with_enter_and_saved(lib_figs, page_on):
    lib, figs = lib_figs
    with running(lib, suggest=fake_suggest(figs, source=2, confidence=0.72)) as server:
        page = page_on(server, 1)
        banner = page.locator("#suggestion")
        banner.wait_for(state="visible")
        page.wait_for_function("() => gbdbLabel.snapshot().suggestion === 2")
        text = banner.inner_text()
        assert "exemplar 2" in text and "72%" in text
        assert all(v is None for v in snap(page)["joints"].values())
        page.keyboard.press("Enter")
        s = snap(page)
        assert s["joints"]["head"]["x"] == pytest.approx(figs[0].joints[0, 0] + 4)
        assert all(s["joints"][n]["visibility"] == "visible" for n in NAMES)
        assert "exemplar 2" in s["message"] and "72%" in s["message"]
        assert banner.is_hidden()  # it would cover the joints now
        origin = page.locator("#origin").inner_text()
        assert "exemplar 2" in origin and "72%" in origin
        save(page)
        assert len(lib.get(1).joints) == 14
        assert lib.get(1).joints[0].y == pytest.approx(figs[0].joints[0, 1] - 3)


def test_page_says_why_there_is_no_suggestion(lib_figs, page_on):
    from gbdb.errors import InputError

    def failing(library, exemplar_id):
        raise InputError("the exemplar's image has no edges to match")

    lib, _ = lib_figs
    with running(lib, suggest=failing) as server:
        page = page_on(server, 1)
        page.wait_for_function("() => /no edges/.test(gbdbLabel.snapshot().suggestionNote)")
        assert "no suggestion" in page.locator("#suggestion").inner_text()
        page.keyboard.press("Enter")  # nothing to accept: nothing happens
        assert all(v is None for v in snap(page)["joints"].values())


def test_next_and_previous_save_first_and_status_follows(lib_figs, page_on):
    lib, figs = lib_figs
    with running(lib, suggest=lambda library, i: None) as server:
        page = page_on(server, 1)
        click_image(page, *figs[0].joints[0])
        assert page.locator("#dirty").is_visible()
        page.keyboard.press("n")
        page.wait_for_selector("body[data-loaded='2']")
        assert [j.name for j in lib.get(1).joints] == ["head"]
        assert page.locator("#position").inner_text() == "Exemplar 2 of 3 · id 2"
        assert page.locator("#progress").inner_text() == "2 of 3 labelled"
        assert page.locator("#dirty").is_hidden()
        assert len(snap(page)["joints"]) == 14 and snap(page)["joints"]["neck"] is not None
        page.keyboard.press("p")
        page.wait_for_selector("body[data-loaded='1']")
        assert snap(page)["joints"]["head"]["x"] == pytest.approx(figs[0].joints[0, 0], abs=0.6)


def test_zoom_with_the_wheel_and_pan_with_space_or_middle_button(lib_figs, page_on):
    lib, _ = lib_figs
    with running(lib, suggest=lambda library, i: None) as server:
        page = page_on(server, 2)
        scale = snap(page)["scale"]
        cx, cy = client_xy(page, 120, 160)
        page.mouse.move(cx, cy)
        page.mouse.wheel(0, -300)
        page.wait_for_function(f"() => gbdbLabel.snapshot().scale > {scale * 1.3}")
        # The point under the cursor stays under it.
        assert client_xy(page, 120, 160) == pytest.approx((cx, cy), abs=1.5)

        joints_before = snap(page)["joints"]
        page.keyboard.down(" ")
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.move(cx + 50, cy + 30, steps=5)
        page.mouse.up()
        page.keyboard.up(" ")
        assert client_xy(page, 120, 160) == pytest.approx((cx + 50, cy + 30), abs=1.5)
        assert snap(page)["joints"] == joints_before  # panning moved no joint

        page.mouse.move(cx, cy)
        page.mouse.down(button="middle")
        page.mouse.move(cx - 40, cy, steps=5)
        page.mouse.up(button="middle")
        assert client_xy(page, 120, 160) == pytest.approx((cx + 10, cy + 30), abs=1.5)
        assert snap(page)["joints"] == joints_before and not snap(page)["dirty"]


def test_refused_save_shows_the_server_message(lib_figs, page_on, monkeypatch):
    lib, figs = lib_figs

    def refuse(*a, **kw):
        raise InputError("part mask 'torso' of size 10 x 10 does not match the image's 240 x 320")

    monkeypatch.setattr(lib, "set_labels", refuse)
    with running(lib, suggest=lambda library, i: None) as server:
        page = page_on(server, 1)
        click_image(page, *figs[0].joints[0])
        page.keyboard.press("s")
        page.wait_for_function("() => /not saved/.test(gbdbLabel.snapshot().message)")
        message = page.locator("#message")
        assert "does not match the image" in message.inner_text()
        assert message.get_attribute("data-kind") == "error"
        assert snap(page)["dirty"]


def test_leaving_with_unsaved_changes_asks_first_and_help_opens(lib_figs, page_on):
    lib, figs = lib_figs
    with running(lib, suggest=lambda library, i: None) as server:
        page = page_on(server, 1)
        page.keyboard.press("?")
        assert page.locator("#help").is_visible()
        page.keyboard.press("Escape")
        assert page.locator("#help").is_hidden()
        click_image(page, *figs[0].joints[0])
        dialogs = []
        page.on("dialog", lambda d: (dialogs.append(d.type), d.dismiss()))
        page.close(run_before_unload=True)
        page.wait_for_timeout(200)
        assert dialogs == ["beforeunload"]


def test_the_page_is_legible_at_1280_by_800(lib_figs, page_on):
    """The layout at the size the issue names: nothing important overflows or hides."""
    lib, _ = lib_figs
    with running(lib, suggest=lambda library, i: None) as server:
        page = page_on(server, 2)
        for sel in ["#save", "#next", "#prev", "#position", "#progress", "#status", "#view"]:
            box = page.locator(sel).bounding_box()
            assert box and box["x"] >= 0 and box["y"] >= 0, sel
            assert box["x"] + box["width"] <= 1280 and box["y"] + box["height"] <= 800, sel
        # Every joint and part row fits in the side panel without scrolling.
        last = page.locator("#parts li").last.bounding_box()
        assert last["y"] + last["height"] <= page.locator("#status").bounding_box()["y"]
        view = page.locator("#view").bounding_box()
        assert view["width"] > 800 and view["height"] > 600
        # The canvas shows the picture: not blank, and as large as the stage allows.
        shot = imageio.decode_image(page.locator("#view").screenshot())
        assert shot.std() > 20
        assert page.evaluate("gbdbLabel.snapshot().scale") > 1.5
