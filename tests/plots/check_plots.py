#!/usr/bin/env python3
"""The pictures of the tools, checked by parsing them (ctest integration_plots).

Runs the built magtrack-cli and magtrack-calibrate on small simulated runs and checks, with
xml.etree: well-formed SVG, the panels, ticks on 1-2-5 steps inside the axes' ranges, ranges that
hold the data, one trace per magnet and axis whose points map back to the CSV's values, the legend
labels; the HTML page is self-contained; bad input gives exit 2 and names the file and the column or
line. Standard library only. Exit 0 when every check holds, 1 otherwise.
"""
import argparse
import csv
import json
import math
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET

NS = "{http://www.w3.org/2000/svg}"
FAILURES = []


def check(condition, what):
    if not condition:
        FAILURES.append(what)
        print("FAIL:", what)
    return condition


def run(args, cwd, expect=0):
    r = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=120)
    check(r.returncode == expect, f"{' '.join(args)}: exit {r.returncode}, expected {expect}\n{r.stderr}")
    return r


def parse_svg(path):
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as e:
        check(False, f"{path}: not well-formed XML: {e}")
        return ET.Element(NS + "svg")


def axes_by_title(root):
    return {g.get("data-title"): g for g in root.iter(NS + "g") if g.get("class") == "axes"}


def ticks(axes, cls):
    return [float(t.get("data-value")) for t in axes.iter(NS + "text") if t.get("class") == "tick " + cls]


def traces(axes):
    return {p.get("data-label"): p for p in axes.iter(NS + "path") if p.get("class") == "trace"}


def legend_labels(root):
    return [t.text for t in root.iter(NS + "text") if t.get("class") == "legend-label"]


def is_one_two_five(step):
    m = step / 10 ** math.floor(math.log10(step) + 1e-9)
    return any(abs(m - k) < 1e-6 for k in (1, 2, 5))


def check_linear_ticks(axes, name):
    """Ticks on a 1-2-5 step, at least three per axis, inside the axes' ranges."""
    lo = {"x-tick": float(axes.get("data-x-min")), "y-tick": float(axes.get("data-y-min"))}
    hi = {"x-tick": float(axes.get("data-x-max")), "y-tick": float(axes.get("data-y-max"))}
    for cls in ("x-tick", "y-tick"):
        t = ticks(axes, cls)
        if not check(len(t) >= 3, f"{name}: {cls}: {len(t)} ticks"):
            continue
        steps = {round(b - a, 9) for a, b in zip(t, t[1:])}
        check(len(steps) == 1 and is_one_two_five(steps.pop()), f"{name}: {cls} steps {t}")
        span = hi[cls] - lo[cls]
        check(all(lo[cls] - 1e-9 * span <= v <= hi[cls] + 1e-9 * span for v in t), f"{name}: {cls} {t} outside")


def trace_points(path):
    """The (x, y) px of a trace, pieces joined."""
    return [(float(x), float(y)) for x, y in re.findall(r"[ML](-?[\d.]+) (-?[\d.]+)", path.get("d"))]


def check_trace_maps_data(axes, trace, xs, ys, name):
    """Each point of the trace is (xs[i], ys[i]) through the axes' mapping (to the 0.1 px written)."""
    bx, by, bw, bh = (float(v) for v in axes.get("data-box").split())
    x0, x1 = float(axes.get("data-x-min")), float(axes.get("data-x-max"))
    y0, y1 = float(axes.get("data-y-min")), float(axes.get("data-y-max"))
    pts = trace_points(trace)
    data = [(x, y) for x, y in zip(xs, ys) if math.isfinite(x) and math.isfinite(y)]
    if not check(len(pts) == len(data), f"{name}: {len(pts)} points drawn, {len(data)} rows"):
        return
    worst = 0.0
    for (px, py), (x, y) in zip(pts, data):
        ex, ey = bx + (x - x0) / (x1 - x0) * bw, by + bh - (y - y0) / (y1 - y0) * bh
        worst = max(worst, abs(px - ex), abs(py - ey))
    check(worst <= 0.051, f"{name}: a point is {worst:.3f} px from its row's value")


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) if k != "status" and not k.endswith("_status") else r[k] for r in rows] for k in rows[0]}


def check_range_holds(axes, values, name, which="y"):
    lo, hi = float(axes.get(f"data-{which}-min")), float(axes.get(f"data-{which}-max"))
    finite = [v for v in values if math.isfinite(v)]
    check(lo <= min(finite) and max(finite) <= hi, f"{name}: {which} range [{lo}, {hi}] misses [{min(finite)}, {max(finite)}]")


def check_one_magnet_run(cli, work):
    run([cli, "track", "--simulate", "--frames", "150", "--truth", "--no-timing", "-q", "-o", "one.csv"], work)
    run([cli, "plot", "one.csv", "-o", "run.svg"], work)
    root = parse_svg(os.path.join(work, "run.svg"))
    check(root.tag == NS + "svg", "run.svg: the root is <svg>")
    data = read_csv(os.path.join(work, "one.csv"))
    panels = axes_by_title(root)
    for title in ("Position", "Trail, top view (xy)", "Fit quality", "Status", "Moment |m|", "Background field B0",
                  "Position error and the Cramer-Rao bound"):
        check(title in panels, f"run.svg: no panel '{title}' (has {sorted(panels)})")
    pos = panels.get("Position")
    if pos is not None:
        check_linear_ticks(pos, "Position")
        tr = traces(pos)
        check(sorted(tr) == ["x", "y", "z"], f"Position: traces {sorted(tr)}")
        for axis in "xyz":
            check_range_holds(pos, data[f"{axis}_mm"], f"Position {axis}")
            if axis in tr:
                check_trace_maps_data(pos, tr[axis], data["time_s"], data[f"{axis}_mm"], f"Position {axis}")
        check(float(pos.get("data-x-min")) == min(data["time_s"]) and float(pos.get("data-x-max")) == max(data["time_s"]),
              "Position: the time axis spans the run")
    trail = panels.get("Trail, top view (xy)")
    if trail is not None:
        check_linear_ticks(trail, "Trail")
        check_range_holds(trail, data["x_mm"], "Trail x", "x")
        check_range_holds(trail, data["y_mm"], "Trail y", "y")
        check(sorted(traces(trail)) == ["fit", "truth"], f"Trail: traces {sorted(traces(trail))}")
    err = panels.get("Position error and the Cramer-Rao bound")
    if err is not None:
        check(err.get("data-log-y") == "1", "error panel: a log axis")
        t = ticks(err, "y-tick")
        check(len(t) >= 2 and all(abs(math.log10(v) - round(math.log10(v))) < 1e-9 or is_one_two_five(v) for v in t),
              f"error panel: log ticks {t}")
        check({"error |fit - truth|", "Cramer-Rao bound", "fit 1-sigma"} <= set(traces(err)), f"error: {sorted(traces(err))}")
        check_range_holds(err, data["crb_mm"], "error panel, the bound")
    status = panels.get("Status")
    if status is not None:
        runs = [r for r in status.iter(NS + "rect") if r.get("class") == "status-run"]
        check(len(runs) >= 1 and all(r.get("data-status") in set(data["status"]) for r in runs), "Status: runs of rows")
    labels = legend_labels(root)
    for want in ("x", "y", "z", "fit", "truth", "chi2/dof", "|m|", "|B0|", "Cramer-Rao bound"):
        check(want in labels, f"run.svg: legend label '{want}' (has {labels})")
    check(any(f"converged {data['status'].count('converged')}" == l for l in labels), "Status: the count in the legend")
    summary = " ".join(t.text or "" for t in root.iter(NS + "text") if t.get("class") == "summary")
    check("150 rows" in summary and "RMS Cramer-Rao bound" in summary, f"run.svg: summary '{summary}'")


def check_html(cli, work):
    run([cli, "plot", "one.csv", "-o", "run.html"], work)
    page = open(os.path.join(work, "run.html"), encoding="utf-8").read()
    check(page.startswith("<!DOCTYPE html>"), "run.html: an HTML5 page")
    outside = page.replace('xmlns="http://www.w3.org/2000/svg"', "")
    check(not re.search(r"https?://|\bsrc=|\bhref=|@import|url\((?!#)", outside), "run.html: no external reference")
    m = re.search(r"<svg.*</svg>", page, re.S)
    if check(m is not None, "run.html: the SVG inline"):
        try:
            root = ET.fromstring(m.group(0))
            check(len(axes_by_title(root)) == 7, "run.html: the 7 panels")
        except ET.ParseError as e:
            check(False, f"run.html: the inline SVG is not well-formed: {e}")


def check_two_magnets(cli, work):
    run([cli, "track", "--simulate", "--scene", "two-magnets", "--magnets", "2", "--frames", "20", "--truth", "-q",
         "-o", "two.csv"], work)
    run([cli, "plot", "two.csv", "-o", "two.svg"], work)
    root = parse_svg(os.path.join(work, "two.svg"))
    panels = axes_by_title(root)
    data = read_csv(os.path.join(work, "two.csv"))
    pos = panels.get("Position")
    if check(pos is not None, "two.svg: a Position panel"):
        want = sorted(f"m{i} {a}" for i in (1, 2) for a in "xyz")
        check(sorted(traces(pos)) == want, f"two.svg: position traces {sorted(traces(pos))}")
        tr = traces(pos)
        if "m2 z" in tr:
            check_trace_maps_data(pos, tr["m2 z"], data["time_s"], data["m2_z_mm"], "two.svg m2 z")
    trail = panels.get("Trail, top view (xy)")
    if trail is not None:
        check(sorted(traces(trail)) == ["m1 fit", "m1 truth", "m2 fit", "m2 truth"], f"two.svg trail {sorted(traces(trail))}")
    moment = panels.get("Moment |m|")
    if moment is not None:
        check(sorted(traces(moment)) == ["m1 |m|", "m2 |m|"], f"two.svg: |m| traces {sorted(traces(moment))}")
    err = panels.get("Position error and the Cramer-Rao bound")
    if err is not None:
        check({"m1 Cramer-Rao bound", "m2 Cramer-Rao bound"} <= set(traces(err)), "two.svg: a bound per magnet")


def check_jsonl(cli, work):
    run([cli, "track", "--simulate", "--frames", "30", "--format", "jsonl", "-q", "-o", "one.jsonl"], work)
    run([cli, "plot", "one.jsonl", "-o", "jsonl.svg"], work)
    root = parse_svg(os.path.join(work, "jsonl.svg"))
    pos = axes_by_title(root).get("Position")
    rows = [json.loads(line) for line in open(os.path.join(work, "one.jsonl"))]
    if check(pos is not None, "jsonl.svg: a Position panel") and "x" in traces(pos):
        check_trace_maps_data(pos, traces(pos)["x"], [r["time_s"] for r in rows], [r["x_mm"] for r in rows], "jsonl x")


def check_bad_input(cli, work):
    def write(name, text):
        with open(os.path.join(work, name), "w") as f:
            f.write(text)

    def refused(args, *words):
        r = run([cli, "plot"] + args, work, expect=2)
        for w in words:
            check(w in r.stderr, f"plot {' '.join(args)}: stderr lacks '{w}': {r.stderr.strip()}")

    write("empty.csv", "")
    refused(["empty.csv", "-o", "e.svg"], "empty.csv", "empty")
    write("notime.csv", "a,x_mm,y_mm,z_mm\n1,2,3,4\n")
    refused(["notime.csv", "-o", "e.svg"], "notime.csv", "'time_s'")
    write("nopos.csv", "time_s,x_mm\n0,1\n")
    refused(["nopos.csv", "-o", "e.svg"], "nopos.csv", "no position columns", "x_mm")
    write("word.csv", "time_s,x_mm,y_mm,z_mm\n0,1,2,3\n0.01,1,abc,3\n")
    refused(["word.csv", "-o", "e.svg"], "word.csv", "line 3", "'y_mm'", "'abc'")
    write("short.csv", "time_s,x_mm,y_mm,z_mm\n0,1,2\n")
    refused(["short.csv", "-o", "e.svg"], "short.csv", "line 2", "3 cells")
    write("head.csv", "time_s,x_mm,y_mm,z_mm\n")
    refused(["head.csv", "-o", "e.svg"], "head.csv", "no rows")
    write("bad.jsonl", '{"time_s": 0, "x_mm": 1, "y_mm": 2, "z_mm": 3}\n{"time_s": 1, "x_mm": "far"\n')
    refused(["bad.jsonl", "-o", "e.svg"], "bad.jsonl", "line 2")
    refused(["missing.csv", "-o", "e.svg"], "missing.csv")
    check(not os.path.exists(os.path.join(work, "e.svg")), "no picture after bad input")
    before = open(os.path.join(work, "one.csv")).read()
    refused(["one.csv", "-o", "one.csv", "--force"], "one.csv")
    check(open(os.path.join(work, "one.csv")).read() == before, "the input is left as it was")
    refused(["one.csv", "-o", "run.svg"], "already exists", "--force")
    run([cli, "plot", "one.csv", "-o", "run.svg", "--force"], work)


def check_plan(cli, work):
    run([cli, "plan", "--z-mm", "20:30:10", "--format", "svg", "-o", "plan.svg"], work)
    root = parse_svg(os.path.join(work, "plan.svg"))
    panels = axes_by_title(root)
    check(sorted(panels) == ["z = 20.0 mm", "z = 30.0 mm"], f"plan.svg: panels {sorted(panels)}")
    for title, g in panels.items():
        check_linear_ticks(g, f"plan {title}")
        cells = [r for r in g.iter(NS + "rect") if r.get("class") == "cell"]
        check(len(cells) == 121, f"plan {title}: {len(cells)} cells, expected 11 x 11")
        sensors = [r for r in g.iter(NS + "rect") if r.get("class") == "sensor"]
        check(len(sensors) == 8, f"plan {title}: {len(sensors)} sensors drawn")
    bars = [g for g in root.iter(NS + "g") if g.get("class") == "colour-bar"]
    if check(len(bars) == 1, "plan.svg: one colour bar"):
        lo, hi = float(bars[0].get("data-min")), float(bars[0].get("data-max"))
        t = [float(x.get("data-value")) for x in bars[0].iter(NS + "text") if x.get("class") == "tick"]
        check(0 < lo < hi and len(t) >= 2 and all(lo <= v <= hi for v in t), f"plan colour bar [{lo}, {hi}] ticks {t}")
        check(any((x.text or "") == "sigma (mm)" for x in bars[0].iter(NS + "text")), "plan colour bar: its unit")
    # The best cell of the z = 30 mm table (docs/cli.md) is the lower end of the scale or above it.
    check(lo <= 0.051 * 1.02, f"plan colour bar starts at {lo} mm, the z = 20 mm best is below 0.051 mm")


def calibration_csv(path, readings, field_of):
    """Raw counts of 8 sensors (ids 0..7) at 6.6 LSB/uT; field_of(n) gives reading n's field, uT."""
    rng = random.Random(5)
    offsets = [[rng.uniform(-8, 8) for _ in range(3)] for _ in range(8)]
    with open(path, "w") as f:
        f.write(",".join(f"s{k}{a}" for k in range(8) for a in "xyz") + "\n")
        for n in range(readings):
            b = field_of(n)
            f.write(",".join(str(round(6.6 * (b[a] + offsets[k][a]) + rng.gauss(0, 1))) for k in range(8) for a in range(3)) + "\n")


def check_calibration_report(calibrate, work):
    # Rejected: the field turns in the xy plane only, so no sensor has an ellipsoid.
    calibration_csv(os.path.join(work, "flat.csv"), 400,
                    lambda n: (46.5 * math.cos(n * 0.05), 46.5 * math.sin(n * 0.05), 0.0))
    run([calibrate, "flat.csv", "--report", "flat.svg"], work, expect=1)
    root = parse_svg(os.path.join(work, "flat.svg"))
    raw = [p for p in root.iter(NS + "path") if p.get("class") == "raw"]
    check(len(raw) == 8 and all(int(p.get("data-points")) > 100 for p in raw),
          f"flat.svg: the raw readings of every sensor, drawn for a rejected calibration ({[p.get('data-points') for p in raw]})")
    texts = " ".join(t.text or "" for t in root.iter(NS + "text"))
    check(texts.count("REJECTED") == 8 and "raw only" in texts, "flat.svg: says the sensors are rejected")
    # Accepted: directions all over the sphere.
    rng = random.Random(9)

    def anywhere(_n):
        v = [rng.gauss(0, 1) for _ in range(3)]
        s = math.sqrt(sum(x * x for x in v))
        return [46.5 * x / s for x in v]

    calibration_csv(os.path.join(work, "ball.csv"), 1500, anywhere)
    run([calibrate, "ball.csv", "--field-uT", "46.5", "--report", "ball.svg", "--accept-imprecise"], work)
    root = parse_svg(os.path.join(work, "ball.svg"))
    panels = axes_by_title(root)
    hist = next((g for t, g in panels.items() if t.startswith("Stage-1 residuals")), None)
    if check(hist is not None, f"ball.svg: a histogram (panels {sorted(panels)})"):
        check_linear_ticks(hist, "histogram")
        counts = [int(r.get("data-count")) for r in hist.iter(NS + "rect") if r.get("class") == "bar"]
        check(len(counts) == 41 and float(hist.get("data-y-max")) >= max(counts), f"histogram: counts {counts}")
        note = " ".join(t.text or "" for t in root.iter(NS + "text") if (t.text or "").endswith("outside the plotted range")
                        or " residuals in " in (t.text or ""))
        m = re.match(r"(\d+) residuals in 41 bins(?: .*?, (\d+) outside)?", note)
        if check(m is not None, f"histogram: its note '{note}'"):
            check(sum(counts) + int(m.group(2) or 0) == int(m.group(1)) == 8 * 1500, "histogram: every residual counted")
    cons = panels.get("Consistency sqrt(E_k) (Eq. 4), uT")
    if check(cons is not None, "ball.svg: the consistency chart"):
        check([t for t in ticks(cons, "x-tick")] == list(range(8)), "consistency: one tick per sensor")
        check(len(ticks(cons, "y-tick")) >= 3, "consistency: uT ticks")
    sensor_axes = [g for g in root.iter(NS + "g") if g.get("class") == "axes" and g.get("data-title") == ""]
    check(len(sensor_axes) == 8, f"ball.svg: 8 scatter panels with axes ({len(sensor_axes)})")
    for g in sensor_axes[:1]:
        check(len(ticks(g, "x-tick")) >= 3 and len(ticks(g, "y-tick")) >= 3, "scatter panel: uT ticks")
    maps = [g for g in root.iter(NS + "g") if g.get("class") == "coverage"]
    check(len(maps) == 8, f"ball.svg: a coverage map per sensor ({len(maps)})")
    for g in maps[:1]:
        cells = [int(r.get("data-count")) for r in g.iter(NS + "rect") if r.get("class") == "cell"]
        check(len(cells) == 200 and sum(cells) == 1500, f"coverage map: {len(cells)} cells, {sum(cells)} readings")


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cli", required=True)
    ap.add_argument("--calibrate", required=True)
    args = ap.parse_args()
    work = tempfile.mkdtemp(prefix="magtrack-plots-")
    for step in (check_one_magnet_run, check_html, check_two_magnets, check_jsonl, check_bad_input, check_plan):
        step(args.cli, work)
    check_calibration_report(args.calibrate, work)
    if FAILURES:
        print(f"{len(FAILURES)} check(s) failed; files kept in {work}")
        return 1
    shutil.rmtree(work)
    print("all picture checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
