#!/usr/bin/env python3
"""The live view in a real browser: headless Chromium (Selenium, chromium-driver) loads the page that
`magtrack-cli view --simulate --realtime --truth` serves, waits for live poses, and checks that the magnet
marker follows the simulated circle (radius 10 mm at z = 26 mm, one turn in 10 s: sim_scene.cpp,
Scene::paper_circle) within the 1-sigma uncertainty the page itself shows, that the status reads
tracking, that Pause freezes and Clear empties the trail, and that the page loads nothing from
elsewhere. Then two magnets (`view --simulate --scene two-magnets --magnets 2`): both markers follow
their truths (the circles of radius 12 mm at z = 26 mm and 34 mm turning opposite ways: sim_scene.cpp,
Scene::two_magnets) within a few of their 1-sigma, each labelled (m1, m2) in a colour of its own, with
its trail, and each magnet's status reads tracking. Saves screenshots (the test's artefacts) in
--artefacts.

Every wait waits for an event (a line on stderr, a condition in the page), bounded by a deadline.
Skipped (exit 77, ctest SKIP_RETURN_CODE) only when Chromium is not installed.
"""
import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time

SKIP = 77
RADIUS_MM, HEIGHT_MM, PERIOD_S = 10.0, 26.0, 10.0
# A drawn position may differ from the circle by this many of the page's own 1-sigma: 5 sigma over some
# 25 samples is a 1-in-60000 chance per sample for a correct fit.
SIGMAS = 5.0


def find_chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


# Scene::two_magnets: the first magnet anticlockwise at z = 26 mm from angle 0, the second clockwise at
# z = 34 mm from 90 deg, both radius 12 mm, one turn in 10 s.
TWO_RADIUS_MM, TWO_HEIGHTS_MM, TWO_PHASES, TWO_SIGNS = 12.0, (26.0, 34.0), (0.0, math.pi / 2), (1.0, -1.0)


def start_view(cli, extra=()):
    args = [cli, "view", "--simulate", "--realtime", "--truth", "--port", "0", "--frames", "0", "-q", *extra]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    # The URL line comes first; readline returns as soon as it is written (or at exit).
    line = proc.stderr.readline()
    if "live view at " not in line:
        proc.kill()
        raise SystemExit(f"FAIL: magtrack-cli view printed no URL: {line!r} {proc.stderr.read()!r}")
    url = line.split("live view at ", 1)[1].split()[0]
    return proc, url


def make_driver(chromium, driver_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1400,900", "--no-first-run", "--disable-extensions"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(executable_path=driver_path), options=opts)


READ_PAGE = """
const m = document.getElementById('top-magnet'), s = document.getElementById('side-magnet');
const t = document.getElementById('top-truth');
const ts = document.getElementById('v-time').textContent.split('/');
const sig = document.getElementById('v-sigma').textContent.split(',').map(Number);
return {status: document.getElementById('status').textContent, time: Number(ts[0]), seq: Number(ts[1]),
        visible: m.getAttribute('visibility'), x: Number(m.getAttribute('cx')), y: -Number(m.getAttribute('cy')),
        z: -Number(s.getAttribute('cy')), tx: Number(t.getAttribute('cx')), ty: -Number(t.getAttribute('cy')),
        sx: sig[0], sy: sig[1], sz: sig[2],
        trail: Array.from(document.querySelectorAll('#top .trail polyline'))
                    .reduce((n, p) => n + p.getAttribute('points').trim().split(/\\s+/).filter(Boolean).length, 0)};
"""


def check(cond, what):
    if not cond:
        raise AssertionError(what)


def circle_at(t):
    a = 2.0 * math.pi * t / PERIOD_S
    return RADIUS_MM * math.cos(a), RADIUS_MM * math.sin(a)


def sample_page(driver, wait, script, count):
    """What `script` reads off the page at `count` distinct poses 0.1 s of scene time or more apart."""
    samples = []
    last_time = -1.0
    for _ in range(count):
        wait.until(lambda d: d.execute_script(script)["time"] >= last_time + 0.1)
        p = driver.execute_script(script)
        last_time = p["time"]
        samples.append(p)
    return samples


def follow_circle(driver, wait):
    """Samples the drawn marker at 25 distinct poses 0.1 s of scene time or more apart."""
    samples = sample_page(driver, wait, READ_PAGE, 25)
    angles = []
    for p in samples:
        check(p["status"] == "tracking", f"status reads {p['status']!r}, not tracking")
        check(p["visible"] == "visible", "the magnet marker is hidden while tracking")
        ex, ey = circle_at(p["time"])
        sigma_xy = math.hypot(p["sx"], p["sy"])
        err = math.hypot(p["x"] - ex, p["y"] - ey)
        check(err <= SIGMAS * sigma_xy,
              f"t={p['time']:.2f} s: marker at ({p['x']:.3f}, {p['y']:.3f}) mm is {err:.3f} mm from the circle's "
              f"({ex:.3f}, {ey:.3f}); {SIGMAS} sigma = {SIGMAS * sigma_xy:.3f} mm")
        check(abs(p["z"] - HEIGHT_MM) <= SIGMAS * p["sz"],
              f"t={p['time']:.2f} s: side view z {p['z']:.3f} mm, the circle's is {HEIGHT_MM} mm (sz {p['sz']})")
        # The truth marker is drawn where the simulator's magnet is (to the rows' 4 decimals).
        check(math.hypot(p["tx"] - ex, p["ty"] - ey) < 1e-3, f"truth marker at ({p['tx']}, {p['ty']}), expected ({ex}, {ey})")
        angles.append(math.atan2(p["y"], p["x"]))
    swept = sum((b - a + math.pi) % (2 * math.pi) - math.pi for a, b in zip(angles, angles[1:]))
    check(math.degrees(swept) > 60.0, f"the marker swept {math.degrees(swept):.1f} deg counter-clockwise, expected > 60")
    return samples


def check_pause_and_clear(driver, wait):
    page = lambda: driver.execute_script(READ_PAGE)
    server_poses = lambda: driver.execute_script(
        "const r = new XMLHttpRequest(); r.open('GET', '/state.json', false); r.send(); return JSON.parse(r.responseText).counters.poses;")
    driver.find_element("id", "pause").click()
    frozen = page()["seq"]
    # The source goes on: wait until the server has published 50 more poses, then the page must not have moved.
    target = server_poses() + 50
    wait.until(lambda d: server_poses() >= target)
    check(page()["seq"] == frozen, "the page kept updating while paused")
    # Clear while paused: no pose can come in between, so the trail is empty; after Resume it grows again.
    check(page()["trail"] > 10, "no trail drawn")
    driver.find_element("id", "clear").click()
    check(page()["trail"] == 0, f"the trail has {page()['trail']} points right after Clear trail")
    driver.find_element("id", "pause").click()
    wait.until(lambda d: page()["seq"] > frozen and page()["trail"] > 0)


READ_MAGNETS = """
const out = {status: document.getElementById('status').textContent,
             time: Number(document.getElementById('v-time').textContent.split('/')[0]), magnets: []};
for (const id of ['m1', 'm2']) {
  const g = q => document.getElementById(q + '-' + id);
  const m = g('top-magnet'), s = g('side-magnet'), t = g('top-truth'), ts = g('side-truth'), l = g('top-label');
  out.magnets.push({id, status: document.getElementById('v-' + id + '-status').textContent,
    visible: m.getAttribute('visibility'), x: Number(m.getAttribute('cx')), y: -Number(m.getAttribute('cy')),
    z: -Number(s.getAttribute('cy')), truth: t.getAttribute('visibility'), tx: Number(t.getAttribute('cx')),
    ty: -Number(t.getAttribute('cy')), tz: -Number(ts.getAttribute('cy')),
    sigma: document.getElementById('v-' + id + '-sigma').textContent.split(',').map(Number),
    label: l.textContent, label_visible: l.getAttribute('visibility'), fill: getComputedStyle(m).fill,
    trail: Array.from(document.querySelectorAll('#top .trail[data-magnet=' + id + '] polyline'))
                .reduce((n, p) => n + p.getAttribute('points').trim().split(/\\s+/).filter(Boolean).length, 0)});
}
return out;
"""


def ready_script(ids):
    """JavaScript that is true once every element of `ids` exists and the status reads tracking. The page builds
    its marks and table cells after it has fetched the session, which can be after `driver.get` returns: the
    read scripts would meet a missing element."""
    return ("return " + json.dumps(ids) + ".every(q => document.getElementById(q) !== null)"
            " && document.getElementById('status').textContent === 'tracking';")


ONE_MAGNET_READY = ready_script(["top-magnet", "side-magnet", "top-truth", "v-time", "v-sigma"])
TWO_MAGNETS_READY = ready_script([f"{q}-{m}" for m in ("m1", "m2")
                                  for q in ("top-magnet", "side-magnet", "top-truth", "side-truth", "top-label")]
                                 + [f"v-{m}-{c}" for m in ("m1", "m2") for c in ("status", "sigma")] + ["v-time"])


def two_truth_at(t, k):
    a = TWO_PHASES[k] + TWO_SIGNS[k] * 2.0 * math.pi * t / PERIOD_S
    return TWO_RADIUS_MM * math.cos(a), TWO_RADIUS_MM * math.sin(a), TWO_HEIGHTS_MM[k]


def follow_two_magnets(driver, wait):
    """Samples both markers at 20 distinct poses 0.1 s of scene time or more apart."""
    samples = sample_page(driver, wait, READ_MAGNETS, 20)
    for p in samples:
        check(p["status"] == "tracking", f"t={p['time']:.2f} s: status reads {p['status']!r}, not tracking")
        scene_magnets = set()
        for m in p["magnets"]:
            where = f"t={p['time']:.2f} s, {m['id']}"
            check(m["status"] == "tracking", f"{where}: its status reads {m['status']!r}, not tracking")
            check(m["visible"] == "visible" and m["truth"] == "visible", f"{where}: marker or truth ring hidden")
            check(m["label"] == m["id"] and m["label_visible"] == "visible", f"{where}: label {m['label']!r} not shown")
            sx, sy, sz = m["sigma"]
            err = math.hypot(m["x"] - m["tx"], m["y"] - m["ty"])
            check(err <= SIGMAS * math.hypot(sx, sy),
                  f"{where}: marker at ({m['x']:.3f}, {m['y']:.3f}) mm is {err:.3f} mm from its truth "
                  f"({m['tx']:.3f}, {m['ty']:.3f}); {SIGMAS} sigma = {SIGMAS * math.hypot(sx, sy):.3f} mm")
            check(abs(m["z"] - m["tz"]) <= SIGMAS * sz, f"{where}: side view z {m['z']:.3f} mm, its truth's {m['tz']:.3f} (sz {sz})")
            # Its truth ring is one of the scene's magnets where the scene has it at this time.
            k = min((0, 1), key=lambda k: abs(m["tz"] - TWO_HEIGHTS_MM[k]))
            ex, ey, ez = two_truth_at(p["time"], k)
            check(math.dist((m["tx"], m["ty"], m["tz"]), (ex, ey, ez)) < 2e-3,
                  f"{where}: truth ring at ({m['tx']}, {m['ty']}, {m['tz']}), scene magnet {k + 1} at ({ex}, {ey}, {ez})")
            scene_magnets.add(k)
        check(scene_magnets == {0, 1}, f"t={p['time']:.2f} s: both markers follow the same scene magnet")
        check(p["magnets"][0]["fill"] != p["magnets"][1]["fill"], f"m1 and m2 drawn in one colour {p['magnets'][0]['fill']}")
    last = samples[-1]["magnets"]
    check(all(m["trail"] > 10 for m in last), f"trails of {[m['trail'] for m in last]} points")
    return samples


def check_self_contained(driver, url):
    resources = driver.execute_script("return performance.getEntriesByType('resource').map(e => e.name);")
    origin = url.rstrip("/")
    foreign = [r for r in resources if not r.startswith(origin)]
    check(not foreign, f"the page loaded from elsewhere: {foreign}")
    html = driver.page_source
    for ref in ('src="http', "src='http", 'href="http', "@import", "url(http"):
        check(ref not in html, f"the page refers to something outside: {ref}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cli", required=True)
    ap.add_argument("--artefacts", required=True)
    args = ap.parse_args()
    chromium = find_chromium()
    if chromium is None:
        print("SKIP: Chromium is not installed (apt-get install chromium chromium-driver python3-selenium, "
              "or scripts/setup-deps.sh)")
        return SKIP
    driver_path = shutil.which("chromedriver") or "/usr/bin/chromedriver"
    os.makedirs(args.artefacts, exist_ok=True)
    shot = os.path.join(args.artefacts, "live_view.png")
    from selenium.webdriver.support.ui import WebDriverWait

    proc, url = start_view(args.cli)
    driver = None
    try:
        driver = make_driver(chromium, driver_path)
        driver.get(url)
        wait = WebDriverWait(driver, 60, poll_frequency=0.05)
        wait.until(lambda d: d.execute_script(ONE_MAGNET_READY))
        samples = follow_circle(driver, wait)
        check_self_contained(driver, url)
        driver.save_screenshot(shot)
        check(os.path.getsize(shot) > 10000, f"the screenshot {shot} is nearly empty")
        check_pause_and_clear(driver, wait)
        state = json.loads(driver.execute_script(
            "const r = new XMLHttpRequest(); r.open('GET', '/state.json', false); r.send(); return r.responseText;"))
        check(state["streams"]["open"] >= 1, f"no open event stream in state.json: {state['streams']}")
        last = samples[-1]
        print(f"PASS: {len(samples)} samples over {samples[-1]['time'] - samples[0]['time']:.2f} s of the circle, "
              f"last at ({last['x']:.3f}, {last['y']:.3f}, {last['z']:.3f}) mm; screenshot {shot}")
        if not stop_view(proc):
            return 1
        proc = None
        shot = os.path.join(args.artefacts, "live_view_two_magnets.png")
        proc, url = start_view(args.cli, ("--scene", "two-magnets", "--magnets", "2"))
        driver.get(url)
        wait.until(lambda d: d.execute_script(TWO_MAGNETS_READY))
        two = follow_two_magnets(driver, wait)
        driver.save_screenshot(shot)
        check(os.path.getsize(shot) > 10000, f"the screenshot {shot} is nearly empty")
        end = two[-1]["magnets"]
        print(f"PASS: two magnets, {len(two)} samples over {two[-1]['time'] - two[0]['time']:.2f} s, last at "
              + ", ".join(f"{m['id']} ({m['x']:.3f}, {m['y']:.3f}, {m['z']:.3f}) mm" for m in end) + f"; screenshot {shot}")
        return 0
    except AssertionError as e:
        if driver is not None:
            driver.save_screenshot(shot)
        print(f"FAIL: {e} (screenshot {shot})")
        return 1
    finally:
        if driver is not None:
            driver.quit()
        if proc is not None and not stop_view(proc):
            return 1


def stop_view(proc):
    """Ends `magtrack-cli view` as Ctrl-C does; False (and a FAIL line) when it does not end."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
        return True
    except subprocess.TimeoutExpired:
        proc.kill()
        print("FAIL: magtrack-cli view did not end on SIGINT")
        return False
    finally:
        proc.stderr.close()

if __name__ == "__main__":
    sys.exit(main())
