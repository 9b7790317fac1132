"""Opens a page in headless Chromium (the system's, driven by Playwright), waits for rerun's
web viewer to start (it is Wasm that needs seconds), and writes a screenshot; also one of an
empty page to compare against. Prints the address the page ended up at.

usage: screenshot.py URL OUT.png EMPTY.png [SECONDS]
"""

import sys
import time

from playwright.sync_api import sync_playwright

# A closed network: no background connections, no first-run work. WebGL in software
# (SwiftShader), as on a machine without a GPU.
ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
]


def main():
    url, out, empty = sys.argv[1], sys.argv[2], sys.argv[3]
    seconds = float(sys.argv[4]) if len(sys.argv) > 4 else 20.0
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto("about:blank")
        page.screenshot(path=empty)
        page.goto(url, wait_until="load", timeout=60_000)
        # The viewer draws into a canvas once its Wasm has started.
        page.wait_for_selector("canvas", timeout=60_000)
        time.sleep(seconds)
        page.screenshot(path=out)
        # Where the page ended up (after any redirect).
        print(page.url)
        browser.close()


if __name__ == "__main__":
    main()
