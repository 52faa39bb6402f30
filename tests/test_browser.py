"""dossier.html in a real browser: headless Chromium driven over the DevTools protocol.

The protocol runs over ``--remote-debugging-pipe`` (file descriptors 3 and 4, messages
ended by NUL bytes), so no websocket library is needed. Checks: no request leaves the
file (every URL the page requests is the file itself or a data: URL; the browser runs
behind a proxy and host rules that fail any network access), no console error or
uncaught exception, every table-of-contents link lands on its section, every figure is
loaded and drawn with a non-zero size, and the page prints to PDF. Screenshots of the
cover and the verdict summary are written to the test's output folder (paths printed).

Skipped, with the reason, only where no Chromium is installed (``.ci/run`` installs
Debian's ``chromium``).
"""

import base64
import json
import os
import select
import shutil
import subprocess
import time

import pytest

from conftest import bundle_from, make_item, svg_figure
from evidence.bundle.items import figure_entry
from evidence.render import render_bundle

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
TIMEOUT_S = 30.0


def _browser() -> str:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    reason = f"no Chromium found on PATH (tried {', '.join(BROWSERS)}); .ci/run installs Debian's chromium"
    print(f"SKIPPED: {reason}")
    pytest.skip(reason)


class Pipe:
    """A minimal DevTools-protocol client over Chromium's --remote-debugging-pipe."""

    def __init__(self, exe: str, profile, log):
        to_child_r, self._w = os.pipe()
        self._r, from_child_w = os.pipe()

        def fds():  # the browser reads commands from fd 3 and writes replies to fd 4
            os.dup2(to_child_r, 3)
            os.dup2(from_child_w, 4)

        args = [exe, "--headless", "--remote-debugging-pipe", "--no-sandbox", "--disable-gpu",
                "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--disable-sync",
                "--disable-background-networking", "--disable-component-update", "--disable-dev-shm-usage",
                "--proxy-server=127.0.0.1:9", "--host-resolver-rules=MAP * ~NOTFOUND",
                f"--user-data-dir={profile}", "--window-size=1200,1600", "about:blank"]
        # close_fds=False: closing would run after fds() and take 3 and 4 away again; the
        # parent's other descriptors are non-inheritable (PEP 446) and stay out of the child
        self.proc = subprocess.Popen(args, preexec_fn=fds, close_fds=False, stdout=log, stderr=log,
                                     stdin=subprocess.DEVNULL)
        os.close(to_child_r)
        os.close(from_child_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        """Send one command and wait for its reply (events arriving meanwhile are kept)."""
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        want = self._id
        while True:
            m = self._next()
            if m.get("id") == want:
                if "error" in m:
                    raise AssertionError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def open(self, url: str) -> str:
        """A new tab showing ``url``, loaded; returns its session id (Page, Runtime, Log, Network enabled)."""
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.send(f"{domain}.enable", session=session)
        self.send("Page.navigate", {"url": url}, session=session)
        self.wait_event("Page.loadEventFired")
        return session

    def wait_event(self, method: str) -> dict:
        for i, e in enumerate(self.events):
            if e.get("method") == method:
                return self.events.pop(i)
        while True:
            m = self._next()
            if m.get("method") == method:
                return m
            self.events.append(m)

    def _next(self) -> dict:
        deadline = time.monotonic() + TIMEOUT_S
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self._r], [], [], max(left, 0))
            if not ready:
                raise AssertionError(f"Chromium did not answer within {TIMEOUT_S:.0f} s")
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise AssertionError("Chromium closed the DevTools pipe (crashed?)")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return json.loads(raw)

    def close(self):
        try:
            self.send("Browser.close")
        except AssertionError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)
        os.close(self._r)


CHECKS_JS = r"""
(() => {
  const out = {toc: [], figures: [], internal_broken: []};
  for (const a of document.querySelectorAll('nav.toc a[href^="#"], #contents a[href^="#"]')) {
    const id = decodeURIComponent(a.getAttribute('href').slice(1));
    const el = document.getElementById(id);
    let top = null, atEnd = false;
    if (el) {
      location.hash = '#' + id;   // what following the link does
      top = el.getBoundingClientRect().top;
      atEnd = Math.ceil(window.scrollY + window.innerHeight) >= document.documentElement.scrollHeight;
    }
    out.toc.push({id, found: !!el, top, atEnd});
  }
  for (const a of document.querySelectorAll('a[href^="#"]')) {
    const id = decodeURIComponent(a.getAttribute('href').slice(1));
    if (id && !document.getElementById(id)) out.internal_broken.push(id);
  }
  window.scrollTo(0, 0);
  for (const f of document.querySelectorAll('figure img, figure svg')) {
    const r = f.getBoundingClientRect();
    const style = getComputedStyle(f);
    out.figures.push({tag: f.tagName, w: r.width, h: r.height,
                      loaded: f.tagName !== 'IMG' || (f.complete && f.naturalWidth > 0),
                      visible: style.visibility !== 'hidden' && style.display !== 'none' && style.opacity !== '0',
                      src: (f.getAttribute('src') || '').slice(0, 30)});
  }
  return out;
})()
"""


@pytest.fixture(scope="module")
def dossier(tmp_path_factory):
    """A rendered dossier (HTML only) with an SVG and a PNG figure, a failing and a passing claim."""
    import matplotlib.pyplot as plt
    import numpy as np

    tmp = tmp_path_factory.mktemp("browser")
    stage = tmp / "stage"
    svg = svg_figure(stage, "curve.svg", "svg figure", caption="An SVG figure")
    plt.imsave(stage / "figures" / "atoms.png", np.linspace(0, 1, 64 * 48).reshape(48, 64), cmap="viridis")
    png = figure_entry(stage, "figures/atoms.png", "A PNG figure")
    items = [make_item("ksvd.fit", {"variance_explained": 0.5}, claims=["CLM-DICT"], objectives=["EXP-03"],
                       figures=[svg, png],
                       tables=[{"title": "Rows", "columns": ["a", "b"], "rows": [[1, "x"], [2, "y"]]}]),
             make_item("reliance.split", {"content_share": 0.8}, claims=["CLM-REL"], objectives=["HF-01"])]
    root = bundle_from(tmp, items, stage)
    render_bundle(root, pdf=False)
    return root / "dossier.html"


def test_dossier_in_headless_chromium(dossier, tmp_path):
    exe = _browser()
    log_path = tmp_path / "chromium.log"
    url = dossier.resolve().as_uri()
    with open(log_path, "wb") as log:
        cdp = Pipe(exe, tmp_path / "profile", log)
        try:
            session = cdp.open(url)
            result = cdp.send("Runtime.evaluate", {"expression": CHECKS_JS, "returnByValue": True},
                              session=session)["result"]["value"]
            shots = {}
            for name, selector in (("cover", "#cover"), ("summary", "#summary, #verdicts")):
                rect = cdp.send("Runtime.evaluate", {"expression": (
                    f"(() => {{ const r = document.querySelector('{selector}').getBoundingClientRect(); "
                    f"return {{x: r.left + scrollX, y: r.top + scrollY, width: r.width, height: r.height}}; }})()"),
                    "returnByValue": True}, session=session)["result"]["value"]
                png = cdp.send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True,
                                                          "clip": {**rect, "scale": 1}}, session=session)
                shots[name] = tmp_path / f"{name}.png"
                shots[name].write_bytes(base64.b64decode(png["data"]))
            pdf = base64.b64decode(cdp.send("Page.printToPDF", {"printBackground": True}, session=session)["data"])
            (tmp_path / "dossier-chromium.pdf").write_bytes(pdf)
        finally:
            cdp.close()
    events = cdp.events
    print(f"screenshots: {shots['cover']} {shots['summary']}\nprinted: {tmp_path / 'dossier-chromium.pdf'}\n"
          f"browser log: {log_path}")

    requested = [e["params"]["request"]["url"] for e in events if e.get("method") == "Network.requestWillBeSent"]
    assert url in requested  # the oracle: requests are seen at all
    leaving = [u for u in requested if u != url and not u.startswith("data:")]
    assert not leaving, f"the dossier requested {leaving}"
    failed = [e["params"] for e in events if e.get("method") == "Network.loadingFailed"]
    assert not failed, failed

    errors = [e["params"]["entry"]["text"] for e in events
              if e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error"]
    errors += [" ".join(str(a.get("value", a.get("description", ""))) for a in e["params"]["args"]) for e in events
               if e.get("method") == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "assert")]
    errors += [e["params"]["exceptionDetails"]["text"] for e in events if e.get("method") == "Runtime.exceptionThrown"]
    assert not errors, errors

    toc = result["toc"]
    assert len(toc) >= 5, toc
    assert all(t["found"] for t in toc), [t["id"] for t in toc if not t["found"]]
    # following a link scrolls its section to the top of the window (or the page cannot scroll further)
    assert all(abs(t["top"]) <= 2 or t["atEnd"] for t in toc), [t for t in toc if abs(t["top"]) > 2 and not t["atEnd"]]
    assert not result["internal_broken"], result["internal_broken"]

    figs = result["figures"]
    assert sum(f["tag"] == "IMG" for f in figs) == 2, figs  # the items' two figures (others are drawn inline)
    assert all(f["loaded"] and f["visible"] and f["w"] > 10 and f["h"] > 10 for f in figs), figs

    assert pdf.startswith(b"%PDF-") and len(pdf) > 10_000
    for p in shots.values():
        assert p.read_bytes().startswith(b"\x89PNG") and p.stat().st_size > 1000
