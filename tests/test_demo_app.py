"""The demo page in a real browser (headless Chromium + selenium) and through gradio_client.

One server for the module (``python -m sato_jax.demo`` on a tiny checkpoint trained here for 2
steps, its default budget set small by the config), one browser. Chromium and chromedriver are
Debian's (``.ci/run`` installs them); WebGL runs on SwiftShader. Without them the browser tests
skip, except under CI=true, where they fail. Waits are on page elements, never on network idle.
"""

from __future__ import annotations

import io
import os
import pathlib
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

import numpy as np
import pytest
from conftest import IN_CI, REPO_ROOT
from train_helpers import SMALL_RUN

from sato_jax.data.procedural import generate as procedural_mesh
from sato_jax.mesh import load_mesh, write_mesh

# One end-to-end server + browser (about a minute), built once: one xdist worker runs the module.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("demo_app")]

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
CHROME_FLAGS = (
    "--headless=new --no-sandbox --use-angle=swiftshader --enable-unsafe-swiftshader "
    "--disable-background-networking --disable-component-update --disable-sync --no-first-run "
    "--window-size=1400,1000"
).split()
BUDGET = 200  # the checkpoint's sampling.max_tokens: the page's and the API's default budget
WAIT = 180  # seconds for a generation that compiles first, on a loaded 2-core CI machine


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("demo_run")
    overrides = SMALL_RUN + ["train.steps=2", f"sampling.max_tokens={BUDGET}"]
    cmd = [sys.executable, "-m", "sato_jax.train", "--config", "configs/tiny.yaml", "--workdir", str(workdir)]
    cmd += ["--no-tensorboard", "--no-progress", *[f"--set={item}" for item in overrides]]
    run = subprocess.run(cmd, cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    return workdir


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(checkpoint):
    port = free_port()
    cmd = [sys.executable, "-m", "sato_jax.demo", "--checkpoint", str(checkpoint), "--port", str(port)]
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        for line in proc.stdout:  # the CLI prints "ready: URL" once the page is served
            lines.append(line)
            if line.startswith("ready: "):
                break
        assert proc.poll() is None, "".join(lines)
        # Keep reading so the server never blocks on a full pipe (Gradio logs handled errors).
        threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True).start()
        yield f"http://127.0.0.1:{port}/"
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.fixture(scope="module")
def browser():
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not os.path.exists(p)]
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        missing.append("selenium (pip install -r requirements-demo.txt)")
    if missing:
        why = f"the browser test needs {', '.join(missing)} (apt-get install chromium chromium-driver)"
        pytest.fail(f"CI=true and {why}") if IN_CI else pytest.skip(why)
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="sato_demo_chromium.")
    for flag in CHROME_FLAGS + [f"--user-data-dir={profile}"]:
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    yield driver
    driver.quit()
    shutil.rmtree(profile, ignore_errors=True)


def wait_for(predicate, timeout: float, what: str):
    """Poll ``predicate`` (a truthy result ends the wait) every 0.1 s; fail naming ``what``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = predicate()
        if got:
            return got
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def open_page(driver, url):
    from selenium.webdriver.common.by import By

    driver.get(url)
    wait_for(lambda: driver.find_elements(By.CSS_SELECTOR, "#gen-go"), 60, "the Generate button")


def upload(driver, elem_id: str, path) -> None:
    from selenium.webdriver.common.by import By

    driver.find_element(By.CSS_SELECTOR, f"#{elem_id} input[type=file]").send_keys(str(path))
    name = pathlib.Path(path).stem  # the page shows the name and the suffix on two lines
    wait_for(lambda: name in driver.find_element(By.ID, elem_id).text, 30, "the upload")


def drawn_pixels(png: bytes, background=(255, 255, 255)) -> int:
    """Pixels of a screenshot that differ clearly from the viewer's background colour."""
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.int32)
    return int((np.abs(rgb - np.array(background)).sum(axis=-1) > 60).sum())


def test_the_page_generates_from_a_shared_mesh_draws_it_in_3d_and_its_obj_download_has_vt(
    server, browser, shared_meshes_dir, tmp_path
):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    open_page(browser, server)
    upload(browser, "gen-input", shared_meshes_dir / "spot_control_mesh.obj")
    budget = browser.find_element(By.CSS_SELECTOR, "#gen-budget input")
    budget.send_keys(Keys.CONTROL, "a", Keys.DELETE)
    budget.send_keys(str(BUDGET), Keys.TAB)
    browser.find_element(By.ID, "gen-go").click()
    status = lambda: browser.find_element(By.ID, "gen-status").text  # noqa: E731
    wait_for(lambda: "compiling" in status() or "generating:" in status(), 60, "the first progress line")
    wait_for(lambda: "generated 1 sequence(s)" in status(), WAIT, "the generation's result")
    canvas = wait_for(
        lambda: browser.find_elements(By.CSS_SELECTOR, "#view-output canvas"), 60, "the 3-D viewer"
    )[0]
    wait_for(lambda: drawn_pixels(canvas.screenshot_as_png) > 500, 60, "the mesh drawn in the viewer")
    if os.environ.get("SATO_DEMO_SCREENSHOT"):  # docs/demo.png is taken this way (docs/demo.md)
        browser.save_screenshot(os.environ["SATO_DEMO_SCREENSHOT"])
    link = browser.find_element(By.CSS_SELECTOR, "#gen-obj a[href]").get_attribute("href")
    obj = tmp_path / "downloaded.obj"
    obj.write_bytes(urllib.request.urlopen(link, timeout=30).read())
    assert any(line.startswith("vt ") for line in obj.read_text().splitlines())
    mesh = load_mesh(obj, uvs=True)
    assert mesh.num_faces > 0 and mesh.uvs is not None


def test_a_bad_upload_shows_one_clear_message_and_the_page_keeps_working(server, browser, tmp_path):
    from selenium.webdriver.common.by import By

    open_page(browser, server)
    bad = tmp_path / "notes.txt"
    bad.write_text("not a mesh")
    upload(browser, "gen-input", bad)
    browser.find_element(By.ID, "gen-go").click()
    body = lambda: browser.find_element(By.TAG_NAME, "body").text  # noqa: E731
    wait_for(lambda: "notes.txt: unsupported file type '.txt'" in body(), 60, "the error message")
    assert "Traceback" not in body()
    browser.find_element(By.CSS_SELECTOR, "#gen-input button[aria-label='Clear']").click()
    mesh = tmp_path / "box.obj"
    write_mesh(mesh, procedural_mesh("rounded_box", 0))
    upload(browser, "gen-input", mesh)
    browser.find_element(By.ID, "gen-go").click()
    status = lambda: browser.find_element(By.ID, "gen-status").text  # noqa: E731
    wait_for(lambda: "box_sato.obj:" in status(), WAIT, "a result after the bad upload")


def test_the_api_generates_for_two_clients_at_once_each_getting_its_own_obj(server, tmp_path):
    from gradio_client import Client, handle_file

    inputs = []
    for family in ("rounded_box", "stairs"):
        path = tmp_path / f"{family}.obj"
        write_mesh(path, procedural_mesh(family, 0))
        inputs.append(path)
    results = [None, None]

    def call(i):  # only the file: every other input has its default (the budget: the config's)
        results[i] = Client(server, verbose=False).predict(handle_file(str(inputs[i])), api_name="/generate")

    threads = [threading.Thread(target=call, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=WAIT)
    for path, got in zip(inputs, results):
        assert got is not None, f"no result for {path.name}"
        obj, message = pathlib.Path(got[0]), got[1]
        assert obj.name == f"{path.stem}_sato.obj" and obj.is_file()
        assert f"{obj.name}:" in message and "generated 1 sequence(s)" in message


def test_stop_through_the_api_ends_that_sessions_run_and_keeps_what_was_made(server, tmp_path):
    from gradio_client import Client, handle_file

    mesh = write_mesh(tmp_path / "box.obj", procedural_mesh("rounded_box", 0))
    client = Client(server, verbose=False)
    budget = 20_000  # seconds of sampling for the tiny model: Stop comes long before the end
    job = client.submit(handle_file(str(mesh)), max_tokens=budget, api_name="/generate")

    def generating():
        units = job.status().progress_data or []
        return any((u.desc or "").startswith("generating:") for u in units)

    wait_for(generating, WAIT, "the first token progress")
    client.predict(api_name="/stop")  # the same client: the same session
    _, message, *_ = job.result(timeout=WAIT)
    assert message.startswith("stopped: kept what was made so far")
    made = int(re.search(r"(\d+) tokens in", message).group(1))
    assert 0 < made < budget and "hit the token budget" not in message
