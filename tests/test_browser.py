"""What a reader does in JupyterLab, in a real (headless) browser.

A module-scoped JupyterLab from this virtual environment serves a throw-away copy of notebooks/;
headless Chromium (Debian's chromium + chromium-driver, driven by Selenium with both paths given, so
Selenium Manager never runs or downloads anything) opens a notebook, checks that its kernel is
"Python (paperlib)", runs it with Run > Run All Cells, waits until every code cell has run and then
checks that no cell failed and that the plots rendered as images. A screenshot of each finished
notebook is left in the test's tmp_path.

    .venv/bin/python -m pytest -q tests/test_browser.py -s

Without /usr/bin/chromium and /usr/bin/chromedriver (apt-get install -y chromium chromium-driver)
the tests are skipped, unless PAPERLIB_REQUIRE_BROWSER=1 (CI), which makes them fail.
PAPERLIB_BROWSER_TIMEOUT (seconds, default 600) bounds the run of one notebook.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
KERNEL_NAME, KERNEL_DISPLAY_NAME = "paperlib", "Python (paperlib)"
RUN_TIMEOUT = float(os.environ.get("PAPERLIB_BROWSER_TIMEOUT", "600"))
START_TIMEOUT = 120.0  # server start, page load and kernel start, each (all slow under `nice`)
WINDOW = (1400, 1000)


def _unavailable(reason: str):
    """Skip, or fail where the browser is required (PAPERLIB_REQUIRE_BROWSER=1, as CI sets)."""
    if os.environ.get("PAPERLIB_REQUIRE_BROWSER") == "1":
        pytest.fail(f"PAPERLIB_REQUIRE_BROWSER=1 but {reason}", pytrace=False)
    pytest.skip(reason)


def _require_browser() -> None:
    missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not (p.is_file() and os.access(p, os.X_OK))]
    if missing:
        _unavailable(f"no {' and no '.join(missing)} (apt-get install -y chromium chromium-driver)")
    try:
        import selenium  # noqa: F401
    except ImportError:
        _unavailable("the selenium package is not installed in this environment")


# --- JupyterLab server --------------------------------------------------------------------------


@dataclass
class Lab:
    url: str
    token: str
    root: Path
    log: Path

    def api(self, path: str, method: str = "GET", timeout: float = 10):
        req = urllib.request.Request(
            f"{self.url}{path}", method=method, headers={"Authorization": f"token {self.token}"}
        )
        with urllib.request.urlopen(req, timeout=timeout) as r:
            body = r.read()
        return json.loads(body) if body else None

    def log_tail(self, n: int = 40) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return "(no log)"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _descendants(pid: int) -> list:
    try:
        import psutil  # a dependency of ipykernel

        return psutil.Process(pid).children(recursive=True)
    except Exception:
        return []


def _stop_server(proc: subprocess.Popen, lab: Lab) -> None:
    """Shut the server down (its kernels with it); kill whatever of it is left."""
    kids = _descendants(proc.pid)  # kernels run in sessions of their own: remember them now
    if proc.poll() is None:
        try:
            lab.api("/api/shutdown", method="POST", timeout=5)
        except Exception:
            pass
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            for sig, wait in ((signal.SIGTERM, 15), (signal.SIGKILL, 10)):
                try:
                    os.killpg(proc.pid, sig)  # its own session: start_new_session=True
                except ProcessLookupError:
                    break
                try:
                    proc.wait(timeout=wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
    for p in kids:
        try:
            if p.is_running():
                p.kill()
        except Exception:
            pass


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """JupyterLab on 127.0.0.1, root a temporary copy of notebooks/, every Jupyter folder throw-away."""
    _require_browser()
    jupyter = Path(sys.executable).parent / "jupyter"
    if not jupyter.is_file():
        _unavailable(f"no {jupyter} (JupyterLab is not installed in this environment)")
    base = tmp_path_factory.mktemp("lab")
    root = base / "notebooks"
    # The notebooks' relative build_dir="build" then writes into this copy, never into the repository.
    shutil.copytree(REPO / "notebooks", root, ignore=shutil.ignore_patterns("build", ".ipynb_checkpoints"))
    dirs = {
        k: base / k.lower()
        for k in (
            "JUPYTER_RUNTIME_DIR",
            "JUPYTER_CONFIG_DIR",
            "JUPYTER_DATA_DIR",
            "JUPYTERLAB_SETTINGS_DIR",
            "JUPYTERLAB_WORKSPACES_DIR",
            "IPYTHONDIR",
            "MPLCONFIGDIR",
        )
    }
    for d in dirs.values():
        d.mkdir()
    # No news feed and no update check: nothing fetched from the internet, no toast over the notebook.
    settings = dirs["JUPYTERLAB_SETTINGS_DIR"] / "@jupyterlab" / "apputils-extension"
    settings.mkdir(parents=True)
    (settings / "notification.jupyterlab-settings").write_text(
        json.dumps({"fetchNews": "false", "checkForUpdates": False})
    )
    token = secrets.token_hex(24)
    env = {**os.environ, **{k: str(v) for k, v in dirs.items()}, "JUPYTER_TOKEN": token, "PYTHONUNBUFFERED": "1"}
    env.setdefault("OMP_NUM_THREADS", "1")
    # A reader's kernel gets matplotlib's inline backend (ipykernel sets it only when MPLBACKEND is
    # unset): an MPLBACKEND=Agg from the caller's environment would hide every plot.
    env.pop("MPLBACKEND", None)
    port = _free_port()
    cmd = [
        str(jupyter),
        "lab",
        "--no-browser",
        "--ip=127.0.0.1",
        f"--port={port}",
        "--ServerApp.port_retries=0",
        f"--ServerApp.root_dir={root}",
        # safety net should this process die without its finalizers (SIGKILL): the server goes too
        "--ServerApp.shutdown_no_activity_timeout=3600",
        "--MappingKernelManager.cull_idle_timeout=3600",
        "--MappingKernelManager.cull_interval=300",
    ]
    if os.geteuid() == 0:
        cmd.append("--allow-root")
    log = base / "jupyter.log"
    lab = Lab(f"http://127.0.0.1:{port}", token, root, log)
    repo_build = REPO / "notebooks" / "build"
    repo_build_existed = repo_build.exists()
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            cmd,
            cwd=root,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while True:
            if proc.poll() is not None:
                pytest.fail(f"jupyter lab exited ({proc.returncode}) on start:\n{lab.log_tail()}", pytrace=False)
            try:
                lab.api("/api/status", timeout=2)
                break
            except (urllib.error.URLError, ConnectionError, OSError):
                if time.monotonic() > deadline:
                    pytest.fail(
                        f"jupyter lab did not answer in {START_TIMEOUT:.0f} s:\n{lab.log_tail()}", pytrace=False
                    )
                time.sleep(0.25)
        print(f"\nJupyterLab at {lab.url} (root {root}, log {log})")
        yield lab
    finally:
        _stop_server(proc, lab)
    assert repo_build_existed or not repo_build.exists(), f"a notebook wrote into the repository: {repo_build}"


# --- browser ------------------------------------------------------------------------------------


def start_chromium(tmp_path: Path, window=WINDOW, extra=()):
    """Headless Debian Chromium through /usr/bin/chromedriver, `window` (width, height) in size, its profile
    in `tmp_path`; Selenium Manager is forbidden (it would download a browser or driver)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.selenium_manager import SeleniumManager

    def no_selenium_manager(*args, **kwargs):
        raise AssertionError("Selenium Manager was invoked (it would download a browser or driver)")

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        f"--window-size={window[0]},{window[1]}",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
        "--no-first-run",
        "--no-default-browser-check",
        "--disable-extensions",
        "--disable-background-networking",
        "--disable-sync",
        "--disable-component-update",
        "--disable-features=Translate,MediaRouter,OptimizationHints",
        *extra,
    ):
        options.add_argument(arg)
    service = Service(executable_path=str(CHROMEDRIVER), log_output=str(tmp_path / "chromedriver.log"))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(SeleniumManager, "binary_paths", no_selenium_manager)
        driver = webdriver.Chrome(service=service, options=options)
    driver.set_window_size(*window)
    return driver


@pytest.fixture
def browser(lab, tmp_path):
    """Headless Debian Chromium for the JupyterLab tests."""
    driver = start_chromium(tmp_path)
    try:
        yield driver
    finally:
        try:
            driver.quit()
        finally:
            shutil.rmtree(tmp_path / "chromium-profile", ignore_errors=True)


# --- what the reader does -----------------------------------------------------------------------

# The state of the notebook in the current tab, read from JupyterLab 4's DOM.
STATE_JS = r"""
const name = arguments[0];
const tab = document.querySelector('#jp-main-dock-panel .lm-TabBar-tab.lm-mod-current .lm-TabBar-tabLabel');
const panel = [...document.querySelectorAll('#jp-main-dock-panel .jp-NotebookPanel')]
  .find(p => !p.classList.contains('lm-mod-hidden'));
const dialog = document.querySelector('.jp-Dialog');
const dialogText = dialog ? dialog.innerText : null;
if (!panel || !tab || tab.textContent.trim() !== name) return {ready: false, dialog: dialogText};
const cells = [...panel.querySelectorAll('.jp-Notebook .jp-Cell.jp-CodeCell')];
const text = el => (el ? el.textContent : '').trim();
const outputs = [...panel.querySelectorAll('.jp-OutputArea-output')];
return {
  ready: true,
  dialog: dialogText,
  prompts: cells.map(c => text(c.querySelector('.jp-InputArea-prompt'))),
  status: (panel.querySelector('.jp-Notebook-ExecutionIndicator') || {getAttribute: () => null})
            .getAttribute('data-status'),
  kernelName: text(panel.querySelector('[data-jp-item-name="kernelName"]')),
  // JupyterLab 4 renders an error output as data-mime-type="application/vnd.jupyter.stderr", like
  // any stderr text (progress bars, warnings): it is told apart by IPython's traceback. The
  // vnd.jupyter.error selector matches nothing in JupyterLab 4.6; it is kept for other versions.
  errors: [...panel.querySelectorAll('[data-mime-type="application/vnd.jupyter.error"]')]
            .map(e => e.innerText.slice(0, 4000)),
  tracebacks: outputs.map(e => e.textContent)
                .filter(t => t.includes('Traceback (most recent call last)') || /^\s*Cell In\[\d+\], line \d+/m.test(t))
                .map(t => t.slice(0, 4000)),
  stderr: outputs.filter(e => e.getAttribute('data-mime-type') === 'application/vnd.jupyter.stderr')
            .map(e => e.textContent.slice(-1000)),
  images: [...panel.querySelectorAll('.jp-RenderedImage img')]
            .map(i => ({complete: i.complete, width: i.naturalWidth, height: i.naturalHeight})),
  scrollHeight: (panel.querySelector('.jp-WindowedPanel-outer') || {scrollHeight: 0}).scrollHeight,
};
"""


def _wait(driver, name, until, timeout, what):
    deadline, state = time.monotonic() + timeout, None
    while time.monotonic() < deadline:
        state = driver.execute_script(STATE_JS, name)
        if until(state):
            return state
        time.sleep(0.5)
    brief = (
        {k: state.get(k) for k in ("ready", "dialog", "prompts", "status", "kernelName", "images", "stderr")}
        if state
        else state
    )
    pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}; last state: {brief}", pytrace=False)


@contextmanager
def _artefacts_on_failure(driver, lab, out: Path):
    try:
        yield
    except BaseException:
        for what, save in (
            ("screenshot", lambda p: driver.save_screenshot(str(p))),
            ("page", lambda p: p.write_text(driver.page_source)),
        ):
            path = out / ("failure.png" if what == "screenshot" else "failure.html")
            try:
                save(path)
                print(f"\n{what} at failure: {path}")
            except Exception as e:  # the browser may be gone
                print(f"\nno {what} at failure: {e}")
        print(f"\nlast lines of the JupyterLab log ({lab.log}):\n{lab.log_tail()}")
        raise


def _choose_kernel_if_asked(driver, dialog_text: str) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    dialog = driver.find_element(By.CSS_SELECTOR, ".jp-Dialog")
    selects = dialog.find_elements(By.CSS_SELECTOR, "select")
    assert selects, f"unexpected dialog: {dialog_text!r}"
    Select(selects[0]).select_by_visible_text(KERNEL_DISPLAY_NAME)
    dialog.find_element(By.CSS_SELECTOR, ".jp-Dialog-button.jp-mod-accept").click()


def _run_all_cells(driver) -> None:
    """Run > Run All Cells, with the mouse, as a reader does."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    wait = WebDriverWait(driver, 30)
    run_menu = wait.until(
        EC.element_to_be_clickable(
            (
                By.XPATH,
                "//*[@id='jp-MainMenu']//li[contains(@class,'lm-MenuBar-item')]"
                "[.//*[contains(@class,'lm-MenuBar-itemLabel') and normalize-space()='Run']]",
            )
        )
    )
    run_menu.click()
    # by its label: JupyterLab 4 wires the item to "runmenu:run-all", which runs notebook:run-all-cells
    item = wait.until(
        EC.element_to_be_clickable(
            (
                By.XPATH,
                "//*[contains(@class,'lm-Menu-content')]/li[contains(@class,'lm-Menu-item')]"
                "[not(contains(@class,'lm-mod-disabled'))]"
                "[.//*[contains(@class,'lm-Menu-itemLabel') and normalize-space()='Run All Cells']]",
            )
        )
    )
    item.click()


def _screenshot_whole_notebook(driver, path: Path, scroll_height: int) -> None:
    """A window tall enough for the whole notebook, then a screenshot (JupyterLab scrolls inside)."""
    height = max(WINDOW[1], min(scroll_height + 250, 8000))
    driver.set_window_size(WINDOW[0], height)
    time.sleep(1.0)  # relayout; content-visibility paints the cells that came into view
    driver.save_screenshot(str(path))
    driver.set_window_size(*WINDOW)


def _read_notebook_as_a_reader(driver, lab: Lab, name: str, out: Path) -> dict:
    """Open `name`, check its kernel, Run All Cells, wait until done; return the final DOM state."""
    n_code = sum(c["cell_type"] == "code" for c in json.loads((lab.root / name).read_text())["cells"])
    t0 = time.monotonic()
    # ?reset: a fresh workspace, only this notebook open (the server's workspace is shared by tests)
    driver.get(f"{lab.url}/lab/tree/{name}?reset&token={lab.token}")

    def kernel_ready(s):
        if s.get("dialog"):
            _choose_kernel_if_asked(driver, s["dialog"])
            return False
        return (
            s["ready"]
            and len(s["prompts"]) == n_code
            and s["status"] == "idle"
            and s["kernelName"] == KERNEL_DISPLAY_NAME
        )

    initial = _wait(
        driver,
        name,
        kernel_ready,
        START_TIMEOUT,
        f"{name} open with its {n_code} code cells and an idle kernel {KERNEL_DISPLAY_NAME!r}",
    )
    sessions = [s for s in lab.api("/api/sessions") if s["path"].endswith(name)]
    assert [s["kernel"]["name"] for s in sessions] == [KERNEL_NAME], sessions
    t_open = time.monotonic()

    _run_all_cells(driver)
    seen = {"busy": False, "stopped_since": None}
    done_re = re.compile(r"^\[\d+\]:$")

    def finished(s):
        if s["errors"] or s["tracebacks"]:
            return True  # a failing cell stops Run All: the rest never gets a count
        running = s["status"] != "idle" or any("*" in p for p in s["prompts"])
        seen["busy"] |= running
        if not (seen["busy"] or s["prompts"] != initial["prompts"]) or running:
            seen["stopped_since"] = None
            return False
        if all(done_re.match(p) for p in s["prompts"]) and len(s["prompts"]) == n_code:
            return True
        # idle, nothing queued, yet cells without a count: Run All stopped (an error not recognised
        # above); finish after a few stable seconds instead of waiting for the timeout
        seen["stopped_since"] = seen["stopped_since"] or time.monotonic()
        return time.monotonic() - seen["stopped_since"] > 5

    state = _wait(driver, name, finished, RUN_TIMEOUT, f"every code cell of {name} to run")
    if state["errors"] or state["tracebacks"]:
        pytest.fail(f"{name}: a cell failed:\n" + "\n---\n".join(state["errors"] + state["tracebacks"]), pytrace=False)
    if not all(done_re.match(p) for p in state["prompts"]):
        pytest.fail(
            f"{name}: Run All Cells stopped with cells not run: prompts {state['prompts']}; "
            f"stderr outputs: {state['stderr']}",
            pytrace=False,
        )
    t_run = time.monotonic()
    # data: URLs decode asynchronously: give the images a moment
    state = _wait(driver, name, lambda s: all(i["complete"] for i in s["images"]), 30, "images to load")

    shot = out / f"{Path(name).stem}.png"
    _screenshot_whole_notebook(driver, shot, state["scrollHeight"])
    print(f"\n{name}: screenshot {shot}")
    print(
        f"{name}: opened + kernel ready {t_open - t0:.1f} s, Run All Cells {t_run - t_open:.1f} s, "
        f"total {time.monotonic() - t0:.1f} s; prompts {state['prompts']}, images "
        f"{[(i['width'], i['height']) for i in state['images']]}"
    )
    return state


@pytest.fixture
def reader(browser, lab, tmp_path):
    """reader(name) runs notebook `name` in the browser; its kernel is shut down afterwards."""
    opened = []

    def read(name):
        opened.append(name)
        with _artefacts_on_failure(browser, lab, tmp_path):
            return _read_notebook_as_a_reader(browser, lab, name, tmp_path)

    yield read
    for s in lab.api("/api/sessions"):  # free the kernel before the next notebook
        if any(s["path"].endswith(n) for n in opened):
            try:
                lab.api(f"/api/sessions/{s['id']}", method="DELETE", timeout=30)
            except Exception:
                pass


def _rendered(state) -> list:
    return [i for i in state["images"] if i["complete"] and i["width"] > 0 and i["height"] > 0]


def test_finetune_notebook_runs_and_plots(reader, lab):
    state = reader("finetune.ipynb")
    assert len(_rendered(state)) >= 1, f"no return-curve plot rendered: images {state['images']}"
    assert (lab.root / "build" / "tiny").is_dir(), "the notebook's relative build_dir did not land in its folder"


def test_pretrain_notebook_runs_and_plots(reader):
    state = reader("pretrain.ipynb")
    assert len(_rendered(state)) >= 2, f"fewer than two diagnostics plots rendered: images {state['images']}"


def test_report_page_shows_every_figure(browser, tmp_path):
    """The report of a profile's results, opened from disk (no server): every figure's image loaded, no path of
    the machine that made it, whole numbers as such, table 3.1 without runs, the paper's values where they belong."""
    import numpy as np
    from fake_results import write_eval_tables
    from selenium.webdriver.common.by import By

    from paperlib.experiment.profiles import get_profile
    from paperlib.reporting import registry

    # results of the figure-4.2 runs (made up: the page is what is tested), then the figures and the report
    build, p, rng = tmp_path / "build", get_profile("tiny"), np.random.default_rng(0)
    fig_runs = registry.get_figure_runs("figure-4.2", p)
    write_eval_tables(fig_runs, build, p, rng)
    for r in fig_runs:
        f = r.eval_table(build, p)
        (f.parent / "run.json").write_text(json.dumps(dict(seed=r.seed, frames=r.budget, train_seconds=60.0)))
    pngs = [f for f in registry.make_figure("figure-4.2", p, build) if f.suffix == ".png"]  # table 3.1 unbuilt
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}
    r = subprocess.run(
        [
            "make",
            "--no-print-directory",
            "report",
            "PROFILE=tiny",
            f"BUILD={build}",
            f"VENV={Path(sys.executable).parent.parent}",
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    page = build / "tiny" / "report" / "index.html"
    browser.get(page.as_uri())
    images = browser.execute_script(
        "return [...document.images].map(i => [i.complete, i.naturalWidth, i.naturalHeight]);"
    )
    browser.save_screenshot(str(tmp_path / "report.png"))
    print(f"\nreport: {page}, screenshot {tmp_path / 'report.png'}, images {images}")
    assert len(images) == len(pngs) == 1
    assert all(done and w > 0 and h > 0 for done, w, h in images), images
    text = browser.find_element(By.TAG_NAME, "body").text
    assert "figure-4.2" in text and "Provenance of every run" in text and "Not built for this profile" in text
    assert str(tmp_path) not in text and "build/tiny (a build folder outside the repository)" in text

    def section(start: str, end: str) -> str:
        return text.split(start, 1)[1].split(end, 1)[0]

    assert "Table A.1, walker_run" in section("figure-4.2:", "figure-4.3:")
    assert "Table A.1, walker_run" not in section("figure-4.3:", "figure-4.4:")
    table_3_1 = section("table-3.1:", "figure-contrastive:")
    assert "Not built" not in table_3_1 and "DIAYN (URLB)" in table_3_1 and "Same" in table_3_1
    browser.find_element(By.CSS_SELECTOR, "details.paperlib-provenance > summary").click()  # opened, as a reader does
    cells = [c.text for c in browser.find_elements(By.CSS_SELECTOR, "details.paperlib-provenance td")]
    assert "1000" in cells and "1000.0" not in cells and "0.0" not in cells, cells[:40]
