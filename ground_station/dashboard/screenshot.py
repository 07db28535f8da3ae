"""A PNG of the page as headless Chromium draws it (Playwright driving the system's browser).

Playwright's own browser download is not used: ``executable_path`` names Debian's chromium.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import sys
from pathlib import Path

WIDTH, HEIGHT = 1600, 1000  # px: the page's two columns side by side


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def launch_args() -> list[str]:
    # Chromium refuses its sandbox to root (containers, CI); elsewhere it keeps it
    return ["--no-sandbox"] if os.geteuid() == 0 else []


async def take(url: str, out: Path, after: float) -> int:
    executable = chromium()
    if executable is None:
        print("dashboard: --screenshot needs chromium on PATH (apt-get install chromium)", file=sys.stderr)
        return 2
    from playwright.async_api import async_playwright

    async with async_playwright() as p:
        browser = await p.chromium.launch(executable_path=executable, headless=True, args=launch_args())
        try:
            page = await browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
            await page.goto(url)
            await asyncio.sleep(after)
            out.parent.mkdir(parents=True, exist_ok=True)
            await page.screenshot(path=str(out), full_page=True)
        finally:
            await browser.close()
    print(f"dashboard: screenshot {out}", flush=True)
    return 0
