"""JupyterLab for real: the notebooks run where ``make lab`` opens them, in headless Chromium.

A person opens the study with ``make lab``: JupyterLab on ``notebooks/``, each kernel
starting in ``notebooks/``, not in the repository root where the runner works. This test
does the same in a copy of the repository (so the notebooks write their results into the
copy, not into ``results/``): it starts JupyterLab with the command ``make lab`` runs
(read from ``make -n lab``), opens notebooks in Debian's Chromium through Selenium, runs
all cells from the **Run** menu, and checks what a person would see: no error output,
the explorer's widgets drawn, a new image after a slider moves, a plot after the focus
sweep button. Screenshots are kept in ``test-artifacts/browser/`` (git-ignored).

``make test`` installs Chromium and its driver when they are missing and sets
``VSR_REQUIRE_BROWSER=1``, so there a missing browser fails the test instead of
skipping it.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import nbformat
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts" / "browser"
CHROMIUM = shutil.which("chromium")
CHROMEDRIVER = shutil.which("chromedriver")
# headless Chromium as root on a machine without network (see the project's notes)
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1500,1100")
TOKEN = "vsr-browser-test"
# the inputs the notebooks read from earlier notebooks, copied with the repository
INPUTS = ("results/02_focus_search/focus_calibration.json", "results/03_fixation/fixation_record.json")
RUN_ALL_TIMEOUT_S = 600
RUN_ALL_RETRY_S = 30      # an idle kernel and no cell run this long after Run All: choose it again
RUN_ALL_TRIES = 3
SERVER_LOG: dict = {}   # the running JupyterLab's log file, for the failure messages

pytestmark = pytest.mark.browser


def _need_browser():
    missing = [name for name, path in (("chromium", CHROMIUM), ("chromedriver", CHROMEDRIVER)) if path is None]
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("the selenium package")
    if missing:
        message = (f"{' and '.join(missing)} not found: `make test` installs them "
                   "(apt-get install chromium chromium-driver; selenium is pinned in environment.txt)")
        if os.environ.get("VSR_REQUIRE_BROWSER") == "1":
            pytest.fail(message)
        pytest.skip(message)


# ------------------------------------------------------------------ the set-up
@pytest.fixture(scope="module")
def clone(tmp_path_factory) -> Path:
    """A copy of the repository's code, notebooks, scenes and the inputs of earlier notebooks."""
    _need_browser()
    root = tmp_path_factory.mktemp("lab") / "clone"
    for folder in ("vsrlib", "notebooks", "scenes"):
        shutil.copytree(REPO / folder, root / folder, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("Makefile", "environment.txt", "pyproject.toml"):
        shutil.copy2(REPO / name, root / name)
    for name in INPUTS:
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, root / name)
    return root


def make_lab_command(root: Path, port: int) -> list:
    """The command ``make lab`` runs (``make -n`` prints it), with a port and a token."""
    lab_args = f"--no-browser --port={port} --ServerApp.ip=127.0.0.1 --IdentityProvider.token={TOKEN}"
    dry = subprocess.run(["make", "-n", "-C", str(root), "lab", f"VENV={sys.prefix}", f"LAB_ARGS={lab_args}"],
                         capture_output=True, text=True, check=True).stdout
    lines = [line for line in dry.splitlines() if " lab notebooks/" in line]
    assert len(lines) == 1, f"`make -n lab` should print one `jupyter lab notebooks/` command, got:\n{dry}"
    return lines[0].split()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def lab(clone, tmp_path_factory):
    """JupyterLab started as ``make lab`` starts it, in the copy; stopped at the end."""
    home = tmp_path_factory.mktemp("jupyter")
    tracker = home / "settings" / "@jupyterlab" / "notebook-extension" / "tracker.jupyterlab-settings"
    tracker.parent.mkdir(parents=True)
    tracker.write_text(json.dumps({"windowingMode": "none"}))    # every cell in the page, for the checks
    news = home / "settings" / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
    news.parent.mkdir(parents=True)
    news.write_text(json.dumps({"fetchNews": "false"}))           # no pop-up over the page
    env = dict(os.environ, PYTHONPATH=str(clone), JUPYTER_CONFIG_DIR=str(home / "config"),
               JUPYTER_RUNTIME_DIR=str(home / "runtime"), JUPYTERLAB_SETTINGS_DIR=str(home / "settings"),
               JUPYTERLAB_WORKSPACES_DIR=str(home / "workspaces"))
    port = _free_port()
    SERVER_LOG["path"] = home / "server.log"
    log = open(home / "server.log", "w")
    server = subprocess.Popen(make_lab_command(clone, port), cwd=clone, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        _wait_for_server(base, server, home / "server.log")
        yield base
    finally:
        server.terminate()
        try:
            server.wait(20)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()


def _wait_for_server(base: str, server, log: Path, timeout_s: float = 120) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if server.poll() is not None:
            pytest.fail(f"JupyterLab exited with status {server.returncode}:\n{log.read_text()[-3000:]}")
        try:
            urllib.request.urlopen(f"{base}/api/status?token={TOKEN}", timeout=5)
            return
        except OSError:
            time.sleep(0.5)
    pytest.fail(f"JupyterLab did not answer within {timeout_s} s:\n{log.read_text()[-3000:]}")


@pytest.fixture(scope="module")
def browser(lab, tmp_path_factory):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in CHROMIUM_FLAGS + (f"--user-data-dir={tmp_path_factory.mktemp('chromium')}",):
        options.add_argument(flag)
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    driver.set_page_load_timeout(120)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        yield driver
    finally:
        driver.quit()


# ------------------------------------------------------------ driving the page
def _wait(condition, timeout_s: float, what: str, driver, shot: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.5)
    driver.save_screenshot(str(ARTIFACTS / f"{shot}-timeout.png"))
    pytest.fail(f"timed out after {timeout_s} s waiting for {what} (screenshot {shot}-timeout.png)\n"
                + page_state(driver))


def page_state(driver) -> str:
    """What the page and the server showed when a wait ran out: the kernel's status, the cells'
    prompts (and the first line of any cell still running), open dialogs, the server log's end."""
    from selenium.webdriver.common.by import By

    lines = [f"kernel status: {_kernel_status(driver)!r}", f"current tab: {_current_tab(driver)!r}",
             f"notebooks in the page: {len(driver.find_elements(By.CSS_SELECTOR, '.jp-NotebookPanel'))}",
             f"prompts: {_prompts(driver)}"]
    for cell in panel(driver).find_elements(By.CSS_SELECTOR, ".jp-CodeCell"):
        prompt = cell.find_elements(By.CSS_SELECTOR, ".jp-InputArea-prompt")
        if prompt and "*" in prompt[0].get_attribute("textContent"):
            source = cell.find_elements(By.CSS_SELECTOR, ".jp-InputArea-editor")
            first = source[0].get_attribute("textContent").strip().splitlines() if source else []
            lines.append(f"still running: {first[0][:120] if first else '?'}")
    lines += [f"dialog: {d.text[:300]!r}" for d in driver.find_elements(By.CSS_SELECTOR, ".jp-Dialog")]
    log = SERVER_LOG.get("path")
    if log is not None and log.is_file():
        lines.append("the end of JupyterLab's log:\n" + "\n".join(log.read_text(errors="replace").splitlines()[-40:]))
    return "\n".join(lines)


def panel(driver):
    """The notebook shown (JupyterLab keeps other open notebooks in the page, hidden)."""
    from selenium.webdriver.common.by import By

    shown = driver.find_elements(By.CSS_SELECTOR, ".jp-NotebookPanel:not(.lm-mod-hidden)")
    return shown[0] if shown else driver


def _kernel_status(driver) -> str:
    from selenium.webdriver.common.by import By

    found = panel(driver).find_elements(By.CSS_SELECTOR, ".jp-Notebook-ExecutionIndicator")
    return found[0].get_attribute("data-status") if found else ""


def _current_tab(driver) -> str:
    """The label of the main area's current tab (the widget JupyterLab's menus act on)."""
    from selenium.webdriver.common.by import By

    tabs = driver.find_elements(By.CSS_SELECTOR, ".jp-MainAreaWidget-tabBar .lm-TabBar-tab.lm-mod-current, "
                                                 "#jp-main-dock-panel .lm-TabBar-tab.lm-mod-current")
    return tabs[0].text.strip() if tabs else ""


def _prompts(driver) -> list:
    from selenium.webdriver.common.by import By

    return [p.get_attribute("textContent").strip()
            for p in panel(driver).find_elements(By.CSS_SELECTOR, ".jp-CodeCell .jp-InputArea-prompt")]


def choose(driver, menu: str, item: str, shot: str) -> None:
    """Click a menu of JupyterLab's menu bar, then one of its items (by their labels)."""
    from selenium.webdriver.common.by import By

    found = [m for m in driver.find_elements(By.CSS_SELECTOR, ".lm-MenuBar-itemLabel") if m.text == menu]
    assert found, f"JupyterLab's menu bar has no {menu} menu"
    found[0].click()

    def entry():
        return [e for e in driver.find_elements(By.CSS_SELECTOR, ".lm-Menu-itemLabel") if e.text == item]

    _wait(entry, 20, f"{menu} > {item}", driver, shot)[0].click()


def _fail_if_kernel_died(driver, name: str) -> None:
    """A dead kernel is a failure to report at once (JupyterLab says so in a dialog), not a wait."""
    from selenium.webdriver.common.by import By

    if any("appears to have died" in d.text for d in driver.find_elements(By.CSS_SELECTOR, ".jp-Dialog")):
        driver.save_screenshot(str(ARTIFACTS / f"{name}-kernel-died.png"))
        pytest.fail(f"the kernel of {name} died (screenshot {name}-kernel-died.png)\n" + page_state(driver))


def _select_kernel_in_dialog(driver) -> bool:
    """Under load JupyterLab may ask which kernel to start ("Select Kernel", the notebook's own
    preselected); a person clicks Select, and so does the test. True when it clicked."""
    from selenium.webdriver.common.by import By

    clicked = False
    for dialog in driver.find_elements(By.CSS_SELECTOR, ".jp-Dialog"):
        if "Select Kernel" in dialog.text:
            buttons = dialog.find_elements(By.CSS_SELECTOR, ".jp-Dialog-button.jp-mod-accept")
            if buttons:
                buttons[0].click()
                clicked = True
    return clicked


def _accept_kernel_dialog(driver) -> bool:
    """:func:`_select_kernel_in_dialog`, for a wait on the kernel: never reports it ready."""
    _select_kernel_in_dialog(driver)
    return False


def open_and_run_all(driver, base: str, name: str) -> None:
    """Open a notebook, wait for its kernel, choose Run > Run All Cells; assert every cell ran
    without an error (a screenshot of the page is saved either way)."""
    from selenium.webdriver.common.by import By

    # each notebook in a workspace of its own: JupyterLab reopens a workspace's notebooks when a page
    # loads, and in a shared one the earlier test's notebook came back beside this one; under load it
    # could end up the current widget, and Run All (which acts on the current widget) ran it instead
    # of this one (seen here: this notebook's kernel idle, its cells never run)
    driver.get(f"{base}/lab/workspaces/{name}/tree/{name}.ipynb?token={TOKEN}")
    _wait(lambda: _accept_kernel_dialog(driver) or _kernel_status(driver) == "idle", 180, f"the kernel of {name}",
          driver, name)
    _wait(lambda: _current_tab(driver) == f"{name}.ipynb", 60, f"{name} to be the current tab", driver, name)
    choose(driver, "Run", "Run All Cells", name)
    asked = {"kernel": False, "at": time.monotonic(), "runs": 1}

    def executed(prompt):
        return prompt.startswith("[") and prompt[1:-2].strip().isdigit()

    def run_all_again():
        asked.update(kernel=False, at=time.monotonic(), runs=asked["runs"] + 1)
        choose(driver, "Run", "Run All Cells", name)

    def finished():
        # the kernel dialog can also come after Run All was chosen (seen under load): then no cell
        # ran, and a person selects the kernel and runs all again
        _fail_if_kernel_died(driver, name)
        if _select_kernel_in_dialog(driver):
            asked["kernel"] = True
            return False
        prompts = _prompts(driver)
        if not prompts or any("*" in p for p in prompts) or _kernel_status(driver) != "idle":
            return False
        if not any(map(executed, prompts)):
            # nothing ran: after the kernel dialog, or when Run All came before the page's kernel
            # connection took requests (seen on CI under load: the kernel idle, every cell "[ ]",
            # for ten minutes); a person runs all again, and so does the test, up to RUN_ALL_TRIES
            if asked["kernel"] or (time.monotonic() - asked["at"] > RUN_ALL_RETRY_S and asked["runs"] < RUN_ALL_TRIES):
                run_all_again()
            return False
        # every cell ran, or the run stopped at a cell that raised (JupyterLab runs no further)
        return all(map(executed, prompts)) or (any(map(executed, prompts)) and error_outputs(driver))

    _wait(finished, RUN_ALL_TIMEOUT_S, f"all cells of {name} to run", driver, name)
    driver.save_screenshot(str(ARTIFACTS / f"{name}-run-all.png"))
    errors = error_outputs(driver)
    assert not errors, f"Run All in JupyterLab stopped at an error in {name}:\n" + "\n---\n".join(errors)
    not_run = [k for k, p in enumerate(_prompts(driver)) if not executed(p)]
    assert not not_run, f"code cells {not_run} of {name} did not run"


def error_outputs(driver) -> list:
    """Texts of the error outputs shown in the page (tracebacks)."""
    from selenium.webdriver.common.by import By

    shown = panel(driver).find_elements(By.CSS_SELECTOR, '.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]')
    texts = [o.get_attribute("textContent") for o in shown]
    return [t[:1500] for t in texts if "Traceback (most recent call last)" in t]


def save_and_read(driver, clone: Path, name: str):
    """Save the notebook through the File menu and read what JupyterLab wrote."""
    from selenium.webdriver.common.by import By

    path = clone / "notebooks" / f"{name}.ipynb"
    before = path.stat().st_mtime_ns
    choose(driver, "File", "Save Notebook", name)
    _wait(lambda: path.stat().st_mtime_ns != before, 60, f"{name} to be saved", driver, name)
    return nbformat.read(str(path), as_version=4)


def saved_errors(nb) -> list:
    return [f"cell {k}: {o.get('ename')}: {o.get('evalue')}" for k, c in enumerate(nb.cells) if c.cell_type == "code"
            for o in c.outputs if o.output_type == "error"]


def element_pixels(element) -> np.ndarray:
    """What the browser shows of an element, as an RGB array."""
    import cv2

    data = np.frombuffer(element.screenshot_as_png, np.uint8)
    return cv2.imdecode(data, cv2.IMREAD_COLOR).astype(np.int16)


# -------------------------------------------------------------------- the tests
def test_figure_notebook_runs_all_cells_in_jupyterlab(browser, lab, clone):
    """01: Run All from notebooks/, as a person would; figures shown, none of its cells fails."""
    from selenium.webdriver.common.by import By

    name = "01_imaging_system"
    open_and_run_all(browser, lab, name)
    figures = panel(browser).find_elements(By.CSS_SELECTOR, ".jp-OutputArea-output img")
    assert len(figures) >= 4, f"expected the 4 figures of {name}, found {len(figures)} images"
    assert all(int(img.get_attribute("naturalWidth") or 0) > 100 for img in figures)
    assert saved_errors(save_and_read(browser, clone, name)) == []
    # its results went into the copy's results folder, resolved from the repository root
    metrics = json.loads((clone / "results" / name / "metrics.json").read_text())
    assert metrics["left_centre_hidden_from_right"] is True
    assert not (clone / "notebooks" / "results").exists()


def _slider(driver, label: str):
    from selenium.webdriver.common.by import By

    for slider in panel(driver).find_elements(By.CSS_SELECTOR, ".widget-slider"):
        labels = slider.find_elements(By.CSS_SELECTOR, ".widget-label")
        if labels and labels[0].text.strip() == label:
            return slider
    pytest.fail(f"no slider labelled {label!r} in the explorer")


def _button(driver, text: str):
    from selenium.webdriver.common.by import By

    found = [b for b in panel(driver).find_elements(By.CSS_SELECTOR, "button.jupyter-button") if b.text.strip() == text]
    assert found, f"no button {text!r} in the explorer"
    return found[0]


def _plots(driver) -> list:
    """The explorer's image widgets other than the two 512 x 512 live images (the plots)."""
    from selenium.webdriver.common.by import By

    return [img for img in panel(driver).find_elements(By.CSS_SELECTOR, ".widget-image")
            if (img.get_attribute("naturalWidth") or "0") not in ("0", "512")]


def _show(driver, element) -> None:
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", element)


# Records, every 20 ms, what the label over the left image says ("preview 1/4" or "full").
WATCH_IMAGE_LABEL = """
window.vsrShown = [];
window.clearInterval(window.vsrWatch);
window.vsrWatch = window.setInterval(() => {
  const labels = [...document.querySelectorAll('.jp-NotebookPanel:not(.lm-mod-hidden) .widget-html small')]
    .map(e => e.textContent.trim()).filter(t => t === 'full' || t.startsWith('preview'));
  const shown = window.vsrShown;
  if (labels.length && shown[shown.length - 1] !== labels[0]) shown.push(labels[0]);
}, 20);
"""


def pan_by_typing(driver, name: str, left, degrees: float) -> None:
    """Type a pan into the slider's readout (as a person can) and check the left image changed:
    first to the preview, then, once the kernel's event loop refines it, to the full frame."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    _show(driver, left)
    before, src_before = element_pixels(left), left.get_attribute("src")
    driver.execute_script(WATCH_IMAGE_LABEL)
    readout = _slider(driver, "pan (deg)").find_element(By.CSS_SELECTOR, ".widget-readout")
    readout.click()
    readout.send_keys(Keys.CONTROL, "a")
    readout.send_keys(f"{degrees:g}", Keys.ENTER)
    _wait(lambda: left.get_attribute("src") != src_before, 120, "a new left image", driver, name)

    def preview_then_full():
        shown = driver.execute_script("return window.vsrShown;")
        return "preview 1/4" in shown and shown[-1] == "full" and shown.index("preview 1/4") < len(shown) - 1

    _wait(preview_then_full, 120, "the preview, then the full frame", driver, name)
    driver.execute_script("window.clearInterval(window.vsrWatch);")
    time.sleep(0.5)   # let the browser draw it
    _show(driver, left)
    after = element_pixels(left)
    driver.save_screenshot(str(ARTIFACTS / f"{name}-pan-{degrees:g}deg.png"))
    # a 5 deg pan moves the scene by about 120 px: far more change than the read noise of a regrab
    assert before.shape == after.shape
    assert np.abs(after - before).mean() > 8.0
    assert panel(driver).find_elements(By.XPATH, f".//*[contains(text(), 'pan {degrees:.3f} deg')]"), \
        "the status line does not show the commanded pan"


def sweep_by_clicking(driver, name: str) -> None:
    """Click the focus sweep button and check that a new, non-blank plot of the criterion appears."""
    from selenium.webdriver.common.by import By

    old = {img.get_attribute("src") for img in _plots(driver)}
    button = _button(driver, "focus sweep")
    _show(driver, button)
    button.click()

    def new_plot():
        done = panel(driver).find_elements(By.XPATH, ".//*[contains(text(), 'windows grabbed')]")
        fresh = [img for img in _plots(driver) if img.get_attribute("src") not in old]
        return done and fresh

    plot = _wait(new_plot, 240, "the focus sweep's plot", driver, name)[0]
    _show(driver, plot)
    driver.save_screenshot(str(ARTIFACTS / f"{name}-focus-sweep.png"))
    pixels = element_pixels(plot)
    assert pixels.shape[0] > 100 and pixels.shape[1] > 200
    assert pixels.std() > 10, "the sweep image is blank"
    assert panel(driver).find_elements(By.XPATH, ".//*[contains(text(), 'peak at step')]")


def test_explore_notebook_widgets_live_in_jupyterlab(browser, lab, clone):
    """00: Run All, then a slider and a button as a person uses them."""
    from selenium.webdriver.common.by import By

    name = "00_explore"
    open_and_run_all(browser, lab, name)
    assert saved_errors(save_and_read(browser, clone, name)) == []
    # the explorer's tree: its nine motor sliders and the sweep range, the two live images
    assert len(panel(browser).find_elements(By.CSS_SELECTOR, ".jupyter-widgets")) >= 30
    assert len(panel(browser).find_elements(By.CSS_SELECTOR, ".widget-slider")) >= 10
    live = [img for img in panel(browser).find_elements(By.CSS_SELECTOR, ".widget-image")
            if img.get_attribute("naturalWidth") == "512"]
    assert len(live) >= 2, "the left and right live images (512 x 512) are not shown"
    pan_by_typing(browser, name, live[0], 5.0)
    sweep_by_clicking(browser, name)
    assert error_outputs(browser) == []
    refused = panel(browser).find_elements(By.XPATH, ".//*[contains(@class, 'widget-output')]"
                                                     "//*[contains(text(), 'failed:') or contains(text(), 'refused:')]")
    assert not refused, f"the explorer reported: {[m.text for m in refused]}"
