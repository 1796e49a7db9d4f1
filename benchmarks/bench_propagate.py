"""Reviewer actions to box 50 consecutive pairs with and without proposals from the next pings.

Run: `nice -n 10 .venv/bin/python benchmarks/bench_propagate.py [--pairs 60] [--window 50] [--count 10]`.
It simulates a survey (`knots simulate`'s defaults, 512 beams x 1500 ranges, seed 3: a pot, a pan and
two divers in view over the first 50 pings), uploads it twice to the real server and drives Debian's
Chromium over the review page as a scripted reviewer who knows the truth boxes. For each pair of the
window, every truth sonar box must end up with a manual box at IOU >= 0.7, by the cheapest actions:

- without propagation: draw each missing box (one drag), with a class key where the class differs;
- with propagation: the same, plus `Shift+T` once on a pair where boxes were drawn (each is
  proposed over the next `--count` pairs); on a pair with proposals, a proposal at IOU >= 0.7 is
  taken instead of a drawing, with `y` for the pair, or `Shift+Y` once when every pending proposal
  is right (on this pair and the later ones: it leaves earlier pairs alone); a wrong proposal is
  superseded by the box drawn over it; a pair with a proposal on no object gets all its boxes
  drawn (`y` would accept that one too), its proposals left unaccepted, so never written.

A drag = 1 action, a key = 1 action. Moving to the next pair (`n`, 49 times) is counted apart, and
in the total. Accepting an automatic box (`a`) costs what a drawing does, so the survey is not
auto-labelled: the counts are the same, and the set-up is quicker. Prints numbers; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.core.boxes import iou  # noqa: E402

GOOD_IOU = 0.7
SAME_OBJECT_IOU = 0.3  # as review-propagate.js: a drawn box supersedes a proposal it overlaps this much
MIN_SIDE_PX = 3.0  # truth boxes thinner than this cannot be drawn by a drag (left out, and counted)
R = "window.knotsReview.api"

Xyxy = tuple[float, float, float, float]


def truth_boxes(
    bundle: Path, classes: list[str], width: int, height: int
) -> list[list[tuple[str, Xyxy]]]:
    """Per ping in time order: the truth sonar boxes (class, polar pixel edges)."""
    out = []
    for path in sorted((bundle / "truth" / "sonar").glob("*.txt")):
        boxes = []
        for line in path.read_text().splitlines():
            if not line.strip():
                continue
            cid, cx, cy, w, h = line.split()[:5]
            x, y, bw, bh = float(cx) * width, float(cy) * height, float(w) * width, float(h) * height
            boxes.append((classes[int(cid)], (x - bw / 2, y - bh / 2, x + bw / 2, y + bh / 2)))
        out.append(boxes)
    return out


def start(work: Path, bundle: Path) -> tuple[subprocess.Popen[bytes], httpx.Client, str, list[int]]:
    """The real server on a free loopback port, with the bundle uploaded twice (one survey per run)."""
    from tests.ui.server import launch, zip_folder

    process, client, url = launch(work, work / "data", timeout_s=120)
    payload = zip_folder(bundle)
    surveys = []
    for _ in range(2):
        resp = client.post("/api/surveys", content=payload, headers={"Content-Type": "application/zip"})
        resp.raise_for_status()
        surveys.append(resp.json()["id"])
    return process, client, url, surveys


class Reviewer:
    """Drives the review page over a window of pairs, counting its actions."""

    def __init__(self, page: Any, client: httpx.Client, classes: list[str], *, propagate: bool) -> None:
        self.page, self.client, self.classes, self.propagate = page, client, classes, propagate
        self.actions = {"drag": 0, "key": 0, "next": 0}
        self.by_key: dict[str, int] = {}
        self.label = classes[0]  # the class of new boxes (the page starts with the first)
        self.drawn_ious: list[float] = []
        self.visited: set[int] = set()
        self.accepted = 0

    def key(self, name: str, kind: str = "key") -> None:
        self.page.keyboard.press(name)
        self.actions[kind] += 1
        self.by_key[name] = self.by_key.get(name, 0) + 1

    def wait_quiet(self) -> None:
        self.page.wait_for_function(f"{R}.proposing() === 0", timeout=60000)

    def draw(self, label: str, box: Xyxy) -> None:
        x0, y0 = self.page.evaluate(f"{R}.pagePoint('sonar', {box[0]}, {box[1]})")
        x1, y1 = self.page.evaluate(f"{R}.pagePoint('sonar', {box[2]}, {box[3]})")
        self.page.mouse.move(x0, y0)
        self.page.keyboard.down("Shift")  # draws even where the drag starts inside another box
        self.page.mouse.down()
        self.page.mouse.move(x1, y1, steps=4)
        self.page.mouse.up()
        self.page.keyboard.up("Shift")
        self.actions["drag"] += 1
        if label != self.label:
            self.key(str(self.classes.index(label) + 1))  # the drawn box is selected: this sets its class
            self.label = label
        drawn = self.page.evaluate(f"{R}.selected()")
        self.drawn_ious.append(iou(box, (drawn["x0"], drawn["y0"], drawn["x1"], drawn["y1"])))

    def review(self, pair_id: int, truth: list[tuple[str, Xyxy]], later: dict[int, list[tuple[str, Xyxy]]],
               manual_later: dict[int, list[dict[str, Any]]], last: bool) -> None:
        page = self.page
        page.wait_for_function(f"window.knotsReview.shownId === {pair_id}", timeout=60000)
        self.visited.add(pair_id)
        shown = page.evaluate(f"{R}.boxes()")
        manual = [b for b in shown if b["modality"] == "sonar" and b["source"] == "manual"]
        todo = [t for t in truth if not any(
            m["label"] == t[0] and iou(t[1], (m["x0"], m["y0"], m["x1"], m["y1"])) >= GOOD_IOU
            for m in manual)]
        good: list[dict[str, Any]] = []
        if self.propagate:
            proposals = page.evaluate(f"{R}.proposals()")
            taken: set[int] = set()
            for p in sorted(proposals, key=lambda q: -q["score"]):
                box = (p["x0"], p["y0"], p["x1"], p["y1"])
                best = max((k for k in range(len(todo)) if k not in taken and todo[k][0] == p["label"]),
                           key=lambda k: iou(todo[k][1], box), default=None)
                if best is not None and iou(todo[best][1], box) >= GOOD_IOU:
                    taken.add(best)
                    good.append(p)
            to_draw = [t for k, t in enumerate(todo) if k not in taken]
            # A wrong proposal on no object the reviewer will box would be accepted by `y` too:
            # then this pair's boxes are all drawn (proposals left unaccepted are never written).
            stray = [p for p in proposals if p not in good and not any(
                t[0] == p["label"] and iou(t[1], (p["x0"], p["y0"], p["x1"], p["y1"])) > SAME_OBJECT_IOU
                for t in to_draw)]
            if stray:
                good, to_draw = [], todo
        else:
            to_draw = todo
        for label, box in sorted(to_draw, key=lambda t: t[0] != self.label):
            self.draw(label, box)
        if self.propagate and to_draw and not last:
            self.key("T")  # every box drawn here, followed to the next pairs
            self.wait_quiet()
        if good:
            everything_right = self.all_pending_right(pair_id, later, manual_later)
            self.key("Y" if everything_right else "y")
            self.accepted += len(good)
            self.wait_quiet()
        if not last:
            self.key("n", "next")

    def all_pending_right(self, pair_id: int, later: dict[int, list[tuple[str, Xyxy]]],
                          manual_later: dict[int, list[dict[str, Any]]]) -> bool:
        """Whether every proposal still pending on the later pairs is a right box of an unboxed object."""
        for key, proposals in self.page.evaluate(f"{R}.allProposals()").items():
            pid = int(key)
            if pid == pair_id or (pid in later and pid in self.visited):
                continue  # Shift+Y writes this pair's and the later pairs' proposals only
            if pid not in later:
                return False  # beyond the window
            objects = [t for t in later[pid] if not any(
                m["label"] == t[0] and iou(t[1], (m["x0"], m["y0"], m["x1"], m["y1"])) >= GOOD_IOU
                for m in manual_later.get(pid, []))]
            used: set[int] = set()
            for p in proposals:
                box = (p["x0"], p["y0"], p["x1"], p["y1"])
                match = [k for k, t in enumerate(objects) if k not in used and t[0] == p["label"]
                         and iou(t[1], box) >= GOOD_IOU]
                if not match:
                    return False
                used.add(match[0])
        return True


def coverage(
    client: httpx.Client, ids: list[int], truth: list[list[tuple[str, Xyxy]]]
) -> tuple[int, int, int]:
    """Truth boxes with a manual box at IOU >= 0.7, all truth boxes, and manual boxes on no object."""
    covered = total = extra = 0
    for pid, objects in zip(ids, truth, strict=True):
        manual = [b for b in client.get(f"/api/pairs/{pid}").json()["boxes"]
                  if b["source"] == "manual" and b["modality"] == "sonar"]
        boxes = [(b["label"], (b["x0"], b["y0"], b["x1"], b["y1"])) for b in manual]
        total += len(objects)
        covered += sum(any(c == t[0] and iou(t[1], m) >= GOOD_IOU for c, m in boxes) for t in objects)
        extra += sum(not any(c == t[0] and iou(t[1], m) > SAME_OBJECT_IOU for t in objects) for c, m in boxes)
    return covered, total, extra


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=60, help="pings simulated")
    parser.add_argument("--window", type=int, default=50, help="consecutive pairs the reviewer boxes")
    parser.add_argument("--start", type=int, default=0, help="first pair of the window (its index)")
    parser.add_argument("--count", type=int, default=10, help="next pairs each proposal covers (t)")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--n-beams", type=int, default=512)
    parser.add_argument("--n-ranges", type=int, default=1500)
    parser.add_argument("--bundle", type=Path, default=None, help="reuse a bundle simulated before")
    args = parser.parse_args()

    from playwright.sync_api import sync_playwright

    from app.core.sim.config import SimConfig
    from app.core.sim.survey import simulate_survey
    from tests.ui.server import CHROMIUM, CHROMIUM_ARGS, sign_in

    work = Path(tempfile.mkdtemp(prefix="bench-propagate-"))
    t0 = time.perf_counter()
    bundle = args.bundle or simulate_survey(
        work / "bundle",
        SimConfig(pairs=args.pairs, seed=args.seed, n_beams=args.n_beams, n_ranges=args.n_ranges,
                  optical_width=480, optical_height=360, calibration_images=0, name="propagation benchmark"),
    )
    survey_json = json.loads((bundle / "survey.json").read_text())
    classes = survey_json["classes"]
    process, client, url, surveys = start(work, bundle)
    setup_s = time.perf_counter() - t0
    results: dict[str, Any] = {}
    try:
        first = client.get(f"/api/surveys/{surveys[0]}/pairs", params={"limit": 1}).json()["data"][0]
        sonar = client.get(f"/api/pairs/{first['id']}").json()["sonar"]
        width, height = sonar["width"], sonar["height"]
        every = truth_boxes(bundle, classes, width, height)
        skipped = sum(1 for ping in every[args.start: args.start + args.window] for _, b in ping
                      if b[2] - b[0] < MIN_SIDE_PX or b[3] - b[1] < MIN_SIDE_PX)
        truth = [[(c, b) for c, b in ping if b[2] - b[0] >= MIN_SIDE_PX and b[3] - b[1] >= MIN_SIDE_PX]
                 for ping in every]
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            for survey_id, propagate in zip(surveys, (False, True), strict=True):
                pairs = client.get(f"/api/surveys/{survey_id}/pairs", params={"limit": 1000}).json()["data"]
                if len(pairs) != len(every):
                    raise RuntimeError(f"{len(pairs)} pairs, {len(every)} truth files: not one pair per ping")
                ids = [p["id"] for p in pairs][args.start: args.start + args.window]
                window_truth = truth[args.start: args.start + args.window]
                later = dict(zip(ids, window_truth, strict=True))
                manual_later = {pid: [b for b in client.get(f"/api/pairs/{pid}").json()["boxes"]
                                      if b["source"] == "manual" and b["modality"] == "sonar"] for pid in ids}
                context = browser.new_context(viewport={"width": 1920, "height": 1080}, base_url=url)
                sign_in(context, url)
                page = context.new_page()
                page.goto(f"/pairs/{ids[0]}")
                page.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=60000)
                page.evaluate(f"document.querySelector('#propagate-count').value = '{args.count}'")
                page.dispatch_event("#propagate-count", "change")
                page.locator("#sonar-canvas").focus()
                reviewer = Reviewer(page, client, classes, propagate=propagate)
                reviewer.key("0")  # the whole frame in view, kept while walking
                t_run = time.perf_counter()
                for k, pid in enumerate(ids):
                    reviewer.review(pid, window_truth[k], later, manual_later, last=k == len(ids) - 1)
                page.evaluate(f"{R}.settle()")
                page.wait_for_function(f"{R}.pending() === 0", timeout=60000)
                run_s = time.perf_counter() - t_run
                covered, total, extra = coverage(client, ids, window_truth)
                corrections = reviewer.actions["drag"] + reviewer.actions["key"]
                results["with_propagation" if propagate else "without_propagation"] = {
                    "actions": corrections + reviewer.actions["next"],
                    "actions_without_next_pair": corrections,
                    "drags": reviewer.actions["drag"],
                    "keys": reviewer.actions["key"],
                    "next_pair_keys": reviewer.actions["next"],
                    "keys_by_name": dict(sorted(reviewer.by_key.items())),
                    "proposals_accepted": reviewer.accepted,
                    "truth_boxes_at_iou_0.7": f"{covered}/{total}",
                    "manual_boxes_on_no_object": extra,
                    "drawn_box_iou_min": round(min(reviewer.drawn_ious), 3) if reviewer.drawn_ious else None,
                    "run_s": round(run_s, 1),
                }
                context.close()
            browser.close()
        plain, prop = results["without_propagation"], results["with_propagation"]
        results["ratio_actions"] = round(prop["actions"] / plain["actions"], 3)
        results["ratio_actions_without_next_pair"] = round(
            prop["actions_without_next_pair"] / plain["actions_without_next_pair"], 3)
        results |= {"window_pairs": len(ids), "count": args.count, "seed": args.seed,
                    "sonar_frame": f"{width}x{height}", "truth_boxes_too_thin_to_draw": skipped,
                    "setup_s": round(setup_s, 1)}
        print(json.dumps(results, indent=2))
    finally:
        client.close()
        process.terminate()
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()


if __name__ == "__main__":
    main()
