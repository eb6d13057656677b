"""The numbers the documentation quotes, from one place: ``docs/numbers.json``.

Run::

    .venv/bin/python bench/doc_numbers.py            # rewrite docs/numbers.json and the pages
    .venv/bin/python bench/doc_numbers.py --check    # exit 1 if a page or the file is stale

``docs/numbers.json`` is made from the shipped models' cards (``nlosnet/zoo/NAME.json``: the
test-split table that ``bench/bench_models.py`` printed and ``train/ship.py`` embedded), so
a number has one source, the benchmark run behind the shipped model. A page quotes a number
as ``<!--n:KEY-->VALUE<!--/n-->``; this command writes each ``VALUE`` from the file, and
``tests/test_docs.py`` fails when a page and the file disagree, so two pages cannot quote
different numbers for one thing.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NUMBERS = REPO / "docs" / "numbers.json"
PAGES = ("README.md", "docs/*.md", "docs/howto/*.md")
MARK = re.compile(r"<!--n:([\w.]+)-->(.*?)<!--/n-->")
LEVELS = {"noise-free": "clean", "1e4 photons": "1e4", "1e3 photons": "1e3",
          "1e2 photons": "1e2", "1e3 + bg 1": "bg"}


def parse_test_table(text: str) -> dict:
    """``{level: {method: {rmse_mm, mae_mm, iou, psnr_db, time_ms}}}`` from the first table
    of a card's ``test_table`` (rows ``| noise | method | RMSE | MAE | IoU | PSNR | time s |``)."""
    out: dict = {}
    for line in text.split("## Each model")[0].splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 7 or cells[0] not in LEVELS:
            continue
        try:
            rmse, mae, iou, psnr, secs = map(float, cells[2:])
        except ValueError:
            continue
        out.setdefault(LEVELS[cells[0]], {})[cells[1]] = {
            "rmse_mm": round(rmse, 1), "mae_mm": round(mae, 1), "iou": round(iou, 3),
            "psnr_db": round(psnr, 1), "time_ms": round(1000 * secs, 1)}
    return out


def collect() -> dict:
    """Every quoted number, by key (flat: ``model.rmse_mm.1e4``, ``lct.rmse_mm.1e4``, ...)."""
    sys.path.insert(0, str(REPO))
    from nlosnet import zoo

    card = zoo.card(zoo.DEFAULT)
    table = parse_test_table(card["test_table"])
    if "1e4" not in table:
        raise SystemExit(f"{zoo.DEFAULT}.json: no test table with a 1e4-photon row")
    nums: dict[str, float | str | int] = {"model.name": zoo.DEFAULT,
                                          "model.parameters": int(card["parameters"])}
    for level, rows in table.items():
        for method, vals in rows.items():
            who = "model" if method == zoo.DEFAULT else method
            for k, v in vals.items():
                nums[f"{who}.{k}.{level}"] = v
        classical = {m: v for m, v in rows.items() if m != zoo.DEFAULT}
        if classical and zoo.DEFAULT in rows:
            best = min(classical, key=lambda m: classical[m]["rmse_mm"])
            nums[f"best_classical.{level}"] = best
            for k, v in classical[best].items():
                nums[f"best_classical.{k}.{level}"] = v
            # mask and albedo: the best classical method at each (as bench_models' second
            # table), which need not be the most accurate in depth
            for k in ("iou", "psnr_db"):
                top = max(classical, key=lambda m: classical[m][k])
                nums[f"best_classical.{k}.{level}"] = classical[top][k]
                nums[f"best_classical.{k}.method.{level}"] = top
            nums[f"ratio.{level}"] = round(rows[zoo.DEFAULT]["rmse_mm"]
                                           / classical[best]["rmse_mm"], 3)
    return dict(sorted(nums.items()))


def fmt(value) -> str:
    """A number as it was rounded (``44.0`` stays ``44.0`` in a column of tenths)."""
    return str(value)


def pages() -> list[Path]:
    found = []
    for pattern in PAGES:
        found += sorted(REPO.glob(pattern))
    return found


def render(text: str, nums: dict, where: str = "") -> str:
    """``text`` with every marked number written from ``nums`` (a missing key is an error)."""
    def sub(m):
        if m.group(1) not in nums:
            raise KeyError(f"{where}: <!--n:{m.group(1)}--> names no number of "
                           f"{NUMBERS.name}")
        return f"<!--n:{m.group(1)}-->{fmt(nums[m.group(1)])}<!--/n-->"

    return MARK.sub(sub, text)


def stale() -> list[str]:
    """What is out of date: the numbers file against the cards, each page against the file."""
    nums = collect()
    problems = []
    if not NUMBERS.exists() or json.loads(NUMBERS.read_text()) != nums:
        problems.append(f"{NUMBERS.relative_to(REPO)}: differs from the shipped cards")
    for page in pages():
        text = page.read_text()
        if render(text, nums, str(page)) != text:
            problems.append(f"{page.relative_to(REPO)}: a quoted number differs from "
                            f"{NUMBERS.name}")
    return problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="only report stale pages (exit 1 when any)")
    args = ap.parse_args()
    if args.check:
        problems = stale()
        print("\n".join(problems) or "docs: every quoted number matches docs/numbers.json")
        return 1 if problems else 0
    nums = collect()
    NUMBERS.write_text(json.dumps(nums, indent=1) + "\n")
    changed = 0
    for page in pages():
        text = page.read_text()
        new = render(text, nums, str(page))
        if new != text:
            page.write_text(new)
            changed += 1
    print(f"{NUMBERS.relative_to(REPO)}: {len(nums)} numbers; {changed} pages rewritten")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
