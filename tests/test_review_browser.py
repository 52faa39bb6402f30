"""The review page of `evidence review` in headless Chromium: set dispositions through the DOM, download
reviews.yaml, and read it back with the gallery stage's loader (tests/test_browser.py drives the browser).

Skipped, with the reason, only where no Chromium is installed.
"""

import json
import time

import yaml

from evidence.artifacts.reviews import CURRENT, SUSPECT, Review, dump_reviews, load_reviews, review_state
from evidence.cli import main

from _review_bundles import ATOMS, gallery_bundle, planted_dictionary
from test_browser import Pipe, _browser

NAME = 'Dr. "Q" </script> Ünïcode: #1'
COMMENT = "fires on bars\nsecond line: {x} [y] \u2028 \U0001f600"

SET_JS = """
(() => {
  const set = (atom, name, value) => {
    const el = document.querySelector(`[data-atom="${atom}"] [data-field="${name}"]`);
    if (el.type === "checkbox") el.checked = value; else el.value = value;
    el.dispatchEvent(new Event("change", {bubbles: true}));
  };
  document.getElementById("default-reviewer").value = %(name)s;
  document.getElementById("default-date").value = "2026-12-20";
  set(4, "disposition", "accepted");                 // reviewer and date come from the defaults
  set(4, "comment", %(comment)s);
  set(2, "disposition", "rejected");
  set(2, "reviewer", "B. Other");
  set(2, "date", "2026-12-21");
  // atom 1: only the comment of its earlier (suspect) review is edited: that is no new judgement, so it
  // keeps the fingerprint it recorded (none) and stays suspect
  set(1, "comment", "typo fixed");
  const a = document.getElementById("download");
  return {href: a.href.slice(0, 5), errors: document.getElementById("problems").textContent};
})()
"""


def test_review_page_round_trip_in_chromium(tmp_path):
    exe = _browser()
    D = planted_dictionary()
    old = Review("unclear", "Old Reviewer", "2026-01-01", "before the re-fit", None)
    root, prints = gallery_bundle(tmp_path, D, {1: old})
    page = tmp_path / "review.html"
    assert main(["review", str(root), "--out", str(page)]) == 0
    downloads = tmp_path / "downloads"
    downloads.mkdir()
    url = page.resolve().as_uri()
    with open(tmp_path / "chromium.log", "wb") as log:
        cdp = Pipe(exe, tmp_path / "profile", log)
        try:
            cdp.send("Browser.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads),
                                                    "eventsEnabled": True})
            session = cdp.open(url)
            js = SET_JS % {"name": json.dumps(NAME), "comment": json.dumps(COMMENT)}
            state = cdp.send("Runtime.evaluate", {"expression": js, "returnByValue": True},
                             session=session)["result"]["value"]
            assert state == {"href": "blob:", "errors": ""}, state
            cdp.send("Runtime.evaluate", {"expression": "document.getElementById('download').click()"},
                     session=session)
            while True:
                e = cdp.wait_event("Browser.downloadProgress")
                if e["params"]["state"] in ("completed", "canceled"):
                    break
            assert e["params"]["state"] == "completed", e
        finally:
            cdp.close()
    events = cdp.events
    requested = [e["params"]["request"]["url"] for e in events if e.get("method") == "Network.requestWillBeSent"]
    assert url in requested and not [u for u in requested if u != url and not u.startswith(("data:", "blob:"))]
    errors = [e["params"]["entry"]["text"] for e in events
              if e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error"]
    errors += [e["params"]["exceptionDetails"]["text"] for e in events if e.get("method") == "Runtime.exceptionThrown"]
    assert not errors, errors  # a CSP violation (the script or style refused) would show here

    for _ in range(50):  # the file is renamed into place once complete
        got = list(downloads.glob("*.yaml"))
        if got:
            break
        time.sleep(0.1)
    (path,) = got
    text = path.read_text("utf-8")
    assert isinstance(yaml.safe_load(text), dict)
    reviews = load_reviews(path, set(ATOMS))  # the gallery stage's loader
    assert reviews[4] == Review("accepted", NAME, "2026-12-20", COMMENT, prints[4])
    assert reviews[2] == Review("rejected", "B. Other", "2026-12-21", "", prints[2])
    assert reviews[1] == old._replace(comment="typo fixed")  # not re-judged: no fingerprint invented for it
    assert {j: review_state(reviews[j], prints[j]).state for j in ATOMS} == {4: CURRENT, 2: CURRENT, 1: SUSPECT}
    assert text == dump_reviews(reviews)  # the page writes the Python writer's format, byte for byte
