"""report.html and index.html, opened for real in headless Chromium (Debian's chromium and
chromium-driver, which .ci/run installs): the video loads and plays, every image loads."""

import json
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from muscleplan import batch, pages
from muscleplan.cli.main import main

from tests.test_batch import _squat_csv

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


@pytest.fixture(scope="module")
def browser():
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install -e '.[test]')")
    if not (CHROMIUM and CHROMEDRIVER):
        pytest.skip("Chromium and ChromeDriver are not installed (apt-get install chromium chromium-driver)")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1200,1600",
                 "--autoplay-policy=no-user-gesture-required"):  # fmt: skip
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def plan_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "demo"
    assert main(["demo", "--out", str(out), "--quiet"]) == 0
    return out


def _wait(driver, script, timeout=30.0):
    deadline = time.time() + timeout
    while True:
        value = driver.execute_script(script)
        if value or time.time() > deadline:
            return value
        time.sleep(0.1)


IMAGES = "return Array.from(document.images).map(i => [i.complete, i.naturalWidth, i.naturalHeight, i.alt])"


def _screenshot_is_a_page(driver, path: Path) -> None:
    driver.save_screenshot(str(path))
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] > 500 and image.shape[1] > 500
    assert image.std() > 20  # text, tables and figures, not a blank page


def test_report_html_plays_its_video_and_shows_every_figure(browser, plan_folder, tmp_path):
    summary = json.loads((plan_folder / "plan.json").read_text())
    page = (plan_folder / "report.html").read_text()
    assert "http://" not in page and "https://" not in page  # nothing from the network
    browser.get((plan_folder / "report.html").as_uri())
    ready = _wait(browser, "return document.getElementById('motion').readyState >= 2")
    assert ready, "the video never reached readyState 2"
    state = browser.execute_script(
        "const v = document.getElementById('motion'); return [v.readyState, v.duration, v.videoWidth, v.error]"
    )
    # one frame per 1/30 s up to and including the end of the longer of plan and expert (3 s)
    assert state[0] >= 2 and state[2] == 960 and state[3] is None
    assert state[1] == pytest.approx(summary["duration_s"] + 1 / 30, abs=0.04)
    browser.execute_script("document.getElementById('motion').play()")
    assert _wait(browser, "return document.getElementById('motion').currentTime > 0.2", timeout=10)
    images = browser.execute_script(IMAGES)
    assert len(images) == len(pages.FIGURES)
    assert all(done and width > 100 and height > 100 for done, width, height, _ in images), images
    text = browser.find_element("tag name", "body").text
    assert "reaches all 2 keyframes" in text and "vasti" in text and "Peak activation per muscle" in text
    _screenshot_is_a_page(browser, tmp_path / "report.png")


def test_index_html_lists_every_trial_with_its_thumbnail(browser, tmp_path):
    _squat_csv(tmp_path / "squat.csv")
    (tmp_path / "manifest.csv").write_text("input,id\nsquat.csv,good\nnowhere.csv,bad\n")
    out = tmp_path / "batch"
    batch.run_batch(tmp_path / "manifest.csv", out, jobs=1, quiet=True)
    browser.get((out / "index.html").as_uri())
    images = browser.execute_script(IMAGES)
    assert len(images) == 2  # the cohort plot and the one trial with a plan
    assert all(done and width > 100 for done, width, _, _ in images), images
    links = browser.execute_script("return Array.from(document.links).map(a => a.getAttribute('href'))")
    assert "good/report.html" in links and "bad/report.html" not in links
    text = browser.find_element("tag name", "body").text
    assert "bad input" in text and "nowhere.csv: no such file" in text
    browser.get((out / "good" / "report.html").as_uri())
    assert _wait(browser, "return document.getElementById('motion').readyState >= 2")
    _screenshot_is_a_page(browser, tmp_path / "index.png")


def test_motion_mp4_is_h264(plan_folder):
    """What browsers play: H.264 in MP4 (OpenCV's mp4v, MPEG-4 Part 2, plays in none)."""
    import av

    with av.open(str(plan_folder / "motion.mp4")) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264" and stream.codec_context.pix_fmt == "yuv420p"
        frame = next(container.decode(stream)).to_ndarray(format="bgr24")
    assert frame.shape == (540, 960, 3) and np.mean(frame) > 200  # white background, figures drawn


def test_plain_words_say_complete_or_incomplete_and_warn_of_a_slipping_foot(plan_folder):
    """The report's first sentences: a complete plan is never called incomplete (it was, for
    every plan without a seat: the 'incomplete' sentence hung on the seat's test); an incomplete
    one says how many keyframes and why; a plan that needs more friction than a shoe gives says
    when and how much, and one that needs less says nothing of it."""
    summary = json.loads((plan_folder / "plan.json").read_text())
    words = pages.plain_words(summary)
    assert summary["complete"] and "incomplete" not in words and "reaches all 2 keyframes" in words
    assert "slip" not in words and summary["fidelity"]["foot_friction_required"] < pages.SHOE_FRICTION
    assert "The plan is incomplete" not in (plan_folder / "report.html").read_text(encoding="utf-8")
    partial = {**summary, "complete": False, "diagnosis": "keyframe 'stand' not reached (budget)"}
    partial["keyframes"] = [dict(summary["keyframes"][0]), {**summary["keyframes"][1], "reached": False}]
    words = pages.plain_words(partial)
    assert "The plan is incomplete: 1 of 2 keyframes reached. Why: keyframe 'stand' not reached (budget)." in words
    assert "reaches all" not in words
    slipping = {**summary, "fidelity": {**summary["fidelity"], "foot_friction_required": 4.02,
                                        "foot_friction_required_at_s": 0.49}}  # fmt: skip
    words = pages.plain_words(slipping)
    assert "At 0.49 s it needs a horizontal force from the floor 4.0 times the vertical one" in words
