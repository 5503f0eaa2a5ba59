"""A headless browser on the view: screenshots for the tests, the README and the bench.

Needs selenium (the `test` extra) and a chromium with its driver (Debian:
`apt-get install chromium chromium-driver`). The flags make chromium draw
WebGL with its software rasteriser (no GPU, no display) and keep it off the
network (no updates, no component downloads).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from palro_svc.errors import Unsupported

FLAGS = ("--headless=new", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
         "--disable-background-networking", "--disable-component-update", "--no-first-run",
         "--disable-dev-shm-usage")


def find_chromium() -> tuple[str, str] | None:
    """(browser, driver) paths, or None."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    driver = shutil.which("chromedriver")
    return (browser, driver) if browser and driver else None


class HeadlessPage:
    """One chromium window on one page. Use as a context manager."""

    def __init__(self, url: str, width: int = 1280, height: int = 800):
        try:
            from selenium import webdriver
            from selenium.webdriver.chrome.service import Service
        except ImportError:
            raise Unsupported("selenium is not installed: pip install 'palro[test]'") from None
        found = find_chromium()
        if found is None:
            raise Unsupported("no chromium and chromedriver here (Debian: apt-get install chromium chromium-driver)")
        self._profile = tempfile.TemporaryDirectory(prefix="palro-chromium-")
        opts = webdriver.ChromeOptions()
        opts.binary_location = found[0]
        for flag in (*FLAGS, f"--window-size={width},{height}", f"--user-data-dir={self._profile.name}"):
            opts.add_argument(flag)
        self.driver = webdriver.Chrome(options=opts, service=Service(found[1]))
        self.driver.set_window_size(width, height)
        self.driver.get(url)

    def png(self, tries: int = 4) -> bytes:
        """A screenshot as PNG bytes. A renderer busy drawing on a loaded
        machine makes chromium give up after 10 s: try again."""
        from selenium.common.exceptions import TimeoutException

        for k in range(tries):
            try:
                return self.driver.get_screenshot_as_png()
            except TimeoutException:
                if k == tries - 1:
                    raise
                time.sleep(2.0)
        raise AssertionError("unreachable")

    def screenshot(self) -> np.ndarray:
        """(H, W, 3) uint8."""
        import io

        from PIL import Image

        return np.asarray(Image.open(io.BytesIO(self.png())).convert("RGB"))

    def save(self, path: Path) -> None:
        from PIL import Image

        Image.fromarray(self.screenshot()).save(path, optimize=True)

    def close(self) -> None:
        try:
            self.driver.quit()
        finally:
            self._profile.cleanup()

    def __enter__(self) -> "HeadlessPage":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def robot_region(img: np.ndarray) -> np.ndarray:
    """The 3D view of the live blueprint: the left 44 % of the page, below its
    top bar and above the time bar (scene.live_blueprint's column shares)."""
    h, w = img.shape[:2]
    return img[int(0.12 * h):int(0.9 * h), :int(0.44 * w)].astype(int)


def changed_fraction(a: np.ndarray, b: np.ndarray, threshold: int = 60) -> float:
    """Share of pixels whose colour differs by more than `threshold` (sum over RGB)."""
    return float((np.abs(a - b).sum(-1) > threshold).mean())


def wait_for_change(page: HeadlessPage, reference: np.ndarray, min_fraction: float, timeout: float,
                    settle_s: float = 3.0) -> tuple[np.ndarray, float]:
    """Screenshots until the robot region differs from `reference` by at least
    `min_fraction` and has stopped changing (the motion is over and the
    viewer caught up). Returns (the last region, its difference)."""
    deadline = time.monotonic() + timeout
    last, frac = None, 0.0
    while time.monotonic() < deadline:
        region = robot_region(page.screenshot())
        frac = changed_fraction(region, reference)
        if frac >= min_fraction and last is not None and changed_fraction(region, last) < 0.002:
            return region, frac
        last = region
        time.sleep(settle_s)
    return (last if last is not None else robot_region(page.screenshot())), frac
