#!/usr/bin/env python3
"""The README's screenshot of the monitor's page: `echolock monitor --virtual --speed 2`,
watched for SECONDS (default 45) by headless Chromium through chromedriver (WebDriver),
then a PNG of the window (1280×900 window).

Usage: python3 bench/monitor_screenshot.py BIN OUT.png [SECONDS]
Standard library only; needs chromium and chromedriver (scripts/test installs them).
"""

import base64
import json
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request


def call(base, method, path, body=None):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base + path, data=data, method=method,
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())["value"]


def main():
    bin_, out = sys.argv[1], sys.argv[2]
    seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 45.0
    mon = subprocess.Popen([bin_, "monitor", "--virtual", "--speed", "2", "--listen", "127.0.0.1:0"],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    url = mon.stdout.readline().strip()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    driver = subprocess.Popen(["chromedriver", f"--port={port}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    profile = tempfile.mkdtemp(prefix="echolock-shot-")
    try:
        for _ in range(100):
            try:
                call(base, "GET", "/status")
                break
            except OSError:
                time.sleep(0.1)
        session = call(base, "POST", "/session", {"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"args": [
                "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                "--window-size=1280,900", f"--user-data-dir={profile}"]}}}})["sessionId"]
        call(base, "POST", f"/session/{session}/url", {"url": url + "#window=60"})
        time.sleep(seconds)
        png = base64.b64decode(call(base, "GET", f"/session/{session}/screenshot"))
        with open(out, "wb") as f:
            f.write(png)
        call(base, "DELETE", f"/session/{session}")
        print(f"{out}: {len(png)} bytes")
    finally:
        driver.terminate()
        driver.wait()
        mon.send_signal(signal.SIGINT)
        mon.wait()


if __name__ == "__main__":
    main()
