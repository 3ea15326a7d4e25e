"""Headless Chromium (Debian's chromium and chromium-driver) driven by Selenium.

The tests that need it skip, saying why, when no chromium is installed; `.ci/run`
installs it and sets ``UWB_REQUIRE_BROWSER=1`` so that there a missing browser fails.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


def need_browser() -> None:
    if CHROMIUM and CHROMEDRIVER:
        return
    why = "no chromium/chromedriver on PATH (apt-get install chromium chromium-driver)"
    if os.environ.get("UWB_REQUIRE_BROWSER") == "1":
        pytest.fail(why)
    pytest.skip(why)


@contextmanager
def chromium(width: int = 1400, height: int = 900, ignore_cert: bool = False):
    """A headless Chromium session (selenium WebDriver) with the browser's console log kept."""
    need_browser()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    os.environ.setdefault("SE_AVOID_STATS", "true")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="uwb-chromium-")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--disable-dev-shm-usage", f"--window-size={width},{height}", f"--user-data-dir={profile}"):
        opts.add_argument(a)
    if ignore_cert:
        opts.add_argument("--ignore-certificate-errors")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=opts)
    try:
        yield drv
    finally:
        drv.quit()
        shutil.rmtree(profile, ignore_errors=True)


def console_errors(drv) -> list[str]:
    """The page's console errors so far (SEVERE entries of the browser log)."""
    return [e["message"] for e in drv.get_log("browser") if e.get("level") == "SEVERE"]


def center_px(drv, css: str) -> tuple[float, float] | None:
    """The centre of the first element matching ``css``, in the map SVG's pixel frame."""
    return drv.execute_script("""
        const e = document.querySelector(arguments[0]); if (!e) return null;
        const r = e.getBoundingClientRect(), m = document.getElementById('map').getBoundingClientRect();
        return [r.left + r.width / 2 - m.left, r.top + r.height / 2 - m.top];""", css)


def to_screen(drv, e: float, n: float) -> tuple[float, float]:
    return drv.execute_script("return window.uwbMap.toScreen(arguments[0], arguments[1]);", e, n)
