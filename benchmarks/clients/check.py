"""Open what geosigns writes in the programs mappers use: GDAL, QGIS, osmium, JOSM and Rerun.

The tests read the outputs back with the libraries that wrote them (pyogrio, pyosmium); a mapper opens
them in other programs, with their own readers. This script runs ``geosigns process`` on a tour (the
sample tour by default) and ``geosigns compare`` against a small OSM extract derived from the tour's
ground truth (one post left out: a NEW finding; one with another sign: CHANGED; the rest SAME), then
opens every file in the client a user would, headless:

- **GDAL** (``ogrinfo``): every layer of ``signs.gpkg`` / ``review.gpkg`` and every GeoJSON, its
  feature count (against what geopandas reads), geometry type and CRS, and no warning; a GeoPackage's
  time fields (``first_seen``, ``time``, ...) DateTime;
- **QGIS** (``qgis_process``, offscreen): a numeric and a text expression over the signs and the review
  findings (``"accuracy_m" > 0``, the status values), which QGIS answers only if it read the fields'
  types: every feature must pass;
- **osmium-tool**: ``osmium fileinfo -e`` counts the nodes of ``signs.osm`` / ``new-signs.osm`` and
  ``osmium check-refs`` finds no dangling reference;
- **JOSM**: ``josm validate`` (JOSM's reader and its validator, the warnings a mapper sees before an
  upload) finds no issue in ``signs.osm`` / ``new-signs.osm``, and the editor under ``xvfb-run`` opens
  ``signs.osm`` offline and logs no error after it;
- **Rerun**: ``rerun rrd verify`` loads ``tour.rrd``.

Install the clients on Debian/Ubuntu with ``apt-get install gdal-bin qgis osmium-tool josm xvfb`` (the
``rerun`` command comes with rerun-sdk); a missing one is reported as skipped, not failed. Needs nothing
from ../shared.

    python benchmarks/clients/check.py [--tour sample_tours/synthetic-ride] [--out benchmarks/clients]

Writes results.md and results.json; exits 1 if a check failed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path

import geopandas as gpd
import pyogrio

from geosigns.export.gpkg import TIME_COLUMNS
from geosigns.provenance import git_revision

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
JOSM_WAIT_S = 45  # JOSM stays open until killed; by then it has read the file and logged any error


def qgis_process() -> str | None:
    """Debian's ``qgis_process`` wrapper passes ``--noversioncheck``, which QGIS 3.22's qgis_process
    rejects; the binary beside it takes the commands as documented."""
    return shutil.which("qgis_process.bin") or shutil.which("qgis_process")


def qgis_env() -> dict[str, str]:
    """Offscreen, and the system's Python found first: QGIS embeds it, and a python3 of pyenv or a venv
    earlier on PATH makes it take that one's library path (then Python support, processing included,
    fails to load)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYENV")}
    return {**env, "QT_QPA_PLATFORM": "offscreen", "PATH": "/usr/bin:/bin:" + env.get("PATH", "")}


@dataclass(frozen=True)
class Check:
    client: str
    file: str
    command: str
    result: str
    ok: bool | None  # None: the client is not installed (skipped)


def run(
    cmd: list[str], timeout_s: float = 300.0, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)


def derived_extract(truth: gpd.GeoDataFrame, path: Path) -> dict[str, int]:
    """An OSM XML extract of the tour's posts: the first left out, the second with another sign."""
    posts = truth.loc[truth["kind"] == "main"].sort_values("post_id")
    root = ET.Element("osm", version="0.6", generator="benchmarks/clients/check.py")
    expected = {"NEW": 0, "CHANGED": 0, "SAME": 0}
    for k, post in enumerate(posts.itertuples()):
        if k == 0:
            expected["NEW"] += 1
            continue
        value = "DE:267" if k == 1 and post.post_traffic_sign != "DE:267" else post.post_traffic_sign
        expected["CHANGED" if value != post.post_traffic_sign else "SAME"] += 1
        node = ET.SubElement(
            root,
            "node",
            id=str(k),
            version="1",
            lat=f"{post.geometry.y:.7f}",
            lon=f"{post.geometry.x:.7f}",
        )
        ET.SubElement(node, "tag", k="traffic_sign", v=value)
        ET.SubElement(node, "tag", k="direction", v=f"{post.direction:.0f}")
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return expected


def gdal_checks(path: Path) -> list[Check]:
    """Each layer as GDAL reads it: features, geometry, CRS, no warning; in a GeoPackage the time fields
    are DateTime (what QGIS's temporal controller needs)."""
    if shutil.which("ogrinfo") is None:
        return [Check("GDAL", path.name, "ogrinfo", "ogrinfo not installed", None)]
    out = []
    for layer, _ in pyogrio.list_layers(path):
        expected = len(gpd.read_file(path, layer=layer))
        cmd = ["ogrinfo", "-ro", "-so", str(path), str(layer)]
        done = run(cmd)
        text = done.stdout
        count = re.search(r"Feature Count: (\d+)", text)
        geometry = re.search(r"Geometry: (.+)", text)
        crs = "EPSG:4326" if re.search(r'ID\["EPSG",\s*4326\]', text) else "other CRS"
        fields = dict(re.findall(r"^(\w+): (\S+) \(", text, flags=re.MULTILINE))
        times = {name: kind for name, kind in fields.items() if name in TIME_COLUMNS}
        untimed = [name for name, kind in times.items() if kind != "DateTime" and path.suffix == ".gpkg"]
        warned = [line for line in done.stderr.splitlines() if line.strip()]
        n = int(count.group(1)) if count else None
        ok = done.returncode == 0 and n == expected and crs == "EPSG:4326" and not warned and not untimed
        result = (
            f"layer {layer}: {n} features ({expected} by geopandas), "
            f"{geometry.group(1).strip() if geometry else 'no geometry'}, {crs}, {len(fields)} fields"
            + (f" ({', '.join(f'{k} {v}' for k, v in times.items())})" if times else "")
            + (f"; stderr: {warned[0]}" if warned else "")
        )
        out.append(Check("GDAL", path.name, " ".join([*cmd[:-2], path.name, str(layer)]), result, ok))
    return out


def qgis_check(path: Path, layer: str | None, expression: str, work: Path) -> Check:
    source = f"{path}|layername={layer}" if layer else str(path)
    shown = f"{path.name}|layername={layer}" if layer else path.name
    qgis = qgis_process()
    if qgis is None:
        return Check("QGIS", shown, "qgis_process", "qgis_process not installed", None)
    target = work / f"qgis-{path.stem}-{layer or 'layer'}.gpkg"
    cmd = [
        qgis,
        "run",
        "native:extractbyexpression",
        f"--INPUT={source}",
        f"--EXPRESSION={expression}",
        f"--OUTPUT={target}",
    ]
    done = run(cmd, env=qgis_env())
    expected = len(gpd.read_file(path, layer=layer) if layer else gpd.read_file(path))
    passed = len(gpd.read_file(target)) if done.returncode == 0 and target.exists() else None
    ok = passed == expected
    result = (
        f"{passed} of {expected} features pass `{expression}`" if passed is not None else done.stderr[-300:]
    )
    return Check("QGIS", shown, f"qgis_process run native:extractbyexpression ({expression})", result, ok)


def osmium_checks(path: Path, nodes: int) -> list[Check]:
    if shutil.which("osmium") is None:
        return [Check("osmium", path.name, "osmium", "osmium-tool not installed", None)]
    info = run(["osmium", "fileinfo", "-e", "-j", str(path)])
    counted = json.loads(info.stdout)["data"]["count"]["nodes"] if info.returncode == 0 else None
    refs = run(["osmium", "check-refs", str(path)])
    said = (refs.stdout + refs.stderr).strip().splitlines()
    return [
        Check(
            "osmium",
            path.name,
            "osmium fileinfo -e -j",
            f"{counted} nodes ({nodes} expected)",
            info.returncode == 0 and counted == nodes,
        ),
        Check(
            "osmium",
            path.name,
            "osmium check-refs",
            said[-1] if said else "",
            refs.returncode == 0,
        ),
    ]


def _josm_env(work: Path) -> dict[str, str]:
    """A fresh JOSM profile in ``work``: no first-start state or preferences of the user's."""
    home = str(work / "josm-home")
    return {**os.environ, "XDG_CONFIG_HOME": home, "XDG_DATA_HOME": home, "XDG_CACHE_HOME": home}


def josm_validate(path: Path, work: Path) -> Check:
    """JOSM's validator (the warnings a mapper sees before uploading) over the file, from its own reader."""
    if shutil.which("josm") is None:
        return Check("JOSM", path.name, "josm validate", "josm not installed", None)
    report = work / f"josm-{path.stem}.geojson"
    cmd = ["josm", "validate", "--input", str(path), "--output", str(report)]
    done = run(cmd, env=_josm_env(work))
    text = report.read_text(encoding="utf-8").strip() if report.exists() else ""
    issues = json.loads(text)["features"] if text else []  # no issue: JOSM writes an empty file
    said = [f"{f['properties'].get('severity')}: {f['properties'].get('message')}" for f in issues]
    ok = done.returncode == 0 and report.exists() and not issues
    result = f"{len(issues)} validator issues" + (f" ({'; '.join(sorted(set(said)))})" if said else "")
    return Check("JOSM", path.name, "josm validate --input FILE --output REPORT", result, ok)


def josm_open(path: Path, work: Path) -> Check:
    """The editor itself, on a virtual display: the file opens as a layer (JOSM logs it) without error."""
    if shutil.which("josm") is None or shutil.which("xvfb-run") is None:
        return Check("JOSM", path.name, "xvfb-run josm", "josm or xvfb-run not installed", None)
    cmd = ["xvfb-run", "-a", "timeout", str(JOSM_WAIT_S), "josm", "--offline=all", str(path)]
    done = run(cmd, timeout_s=JOSM_WAIT_S + 60, env=_josm_env(work))
    log = (done.stdout + done.stderr).splitlines()
    opened = next((i for i, line in enumerate(log) if "Open file:" in line and "completed" in line), None)
    # what JOSM logs after opening, but for what --offline=all keeps it from fetching (its map list)
    after = log[opened + 1 :] if opened is not None else []
    errors = [
        line for line in after if re.search(r"SEVERE|ERROR|Exception", line) and "offline mode" not in line
    ]
    ok = opened is not None and not errors and done.returncode in (0, 124)  # 124: closed by timeout
    result = (log[opened].split("INFO: ", 1)[-1] if opened is not None else "the file was not opened") + (
        f"; then {errors[0].strip()}" if errors else "; no error after it"
    )
    return Check("JOSM", path.name, "xvfb-run josm --offline=all FILE", result, ok)


def rerun_check(path: Path) -> Check:
    if shutil.which("rerun") is None:
        return Check("Rerun", path.name, "rerun rrd verify", "rerun not installed", None)
    done = run(["rerun", "rrd", "verify", str(path)])
    last = (done.stdout + done.stderr).strip().splitlines()
    return Check("Rerun", path.name, "rerun rrd verify", last[-1] if last else "", done.returncode == 0)


def markdown(record: dict) -> str:
    checks = [Check(**c) for c in record["checks"]]
    failed = sum(c.ok is False for c in checks)
    skipped = sum(c.ok is None for c in checks)
    lines = [
        "# geosigns' outputs in the clients mappers use (check.py)",
        "",
        f"`{record['command']}` at git {record['git_revision']}: `geosigns process {record['tour']}` and"
        f" `geosigns compare` against an extract derived from its ground truth (expected findings"
        f" {record['expected_findings']}; compare found {record['findings']}).",
        "",
        f"Clients: {record['versions']}.",
        "",
        f"**{len(checks) - failed - skipped} of {len(checks)} checks passed**, {failed} failed,"
        f" {skipped} skipped (client not installed).",
        "",
        "| client | file | command | result | ok |",
        "|---|---|---|---|---|",
    ]
    for c in checks:
        mark = "skipped" if c.ok is None else ("yes" if c.ok else "**no**")
        lines.append(f"| {c.client} | {c.file} | `{c.command}` | {c.result.replace('|', '/')} | {mark} |")
    return "\n".join(lines) + "\n"


def versions() -> str:
    found = []
    for name, cmd in (
        ("GDAL", ["ogrinfo", "--version"]),
        ("QGIS", [qgis_process() or "qgis_process", "--version"]),
        ("osmium", ["osmium", "--version"]),
        ("Rerun", ["rerun", "--version"]),
    ):
        if shutil.which(cmd[0]) is None:
            continue
        text = run(cmd, env=qgis_env()).stdout.strip().splitlines()
        line = next((t for t in text if re.search(r"\d+\.\d+", t)), "")
        found.append(f"{name}: {line.split(' (')[0].strip()}")
    if shutil.which("dpkg-query") and shutil.which("josm"):
        josm = run(["dpkg-query", "-W", "-f=${Version}", "josm"]).stdout.strip()
        found.append(f"JOSM {josm} (Debian package)")
    return "; ".join(found) or "none"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tour", type=Path, default=Path("sample_tours/synthetic-ride"))
    parser.add_argument("--out", type=Path, default=HERE)
    parser.add_argument("--work", type=Path, help="keep the outputs here (default: a temporary folder)")
    args = parser.parse_args()
    tour = args.tour if args.tour.is_absolute() else REPO / args.tour
    if not (tour / "ground_truth.geojson").is_file():
        parser.error(f"{tour} has no ground_truth.geojson: give a simulated tour (geosigns simulate)")
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        out, review, extract = work / "out", work / "review", work / "extract.osm"
        work.mkdir(parents=True, exist_ok=True)
        expected = derived_extract(gpd.read_file(tour / "ground_truth.geojson"), extract)
        for cmd in (  # --force: a kept --work folder holds the last run's outputs
            ["geosigns", "-q", "process", str(tour), "-o", str(out), "--force"],
            ["geosigns", "-q", "compare", str(out), "--osm", str(extract), "-o", str(review), "--force"],
        ):
            done = run(cmd, timeout_s=1800)
            if done.returncode != 0:
                raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr}")
        signs = gpd.read_file(out / "signs.geojson")
        findings = gpd.read_file(review / "review.geojson")
        statuses = {str(k): int(v) for k, v in findings["status"].value_counts().sort_index().items()}
        new_nodes = int((findings["status"] == "NEW").sum())
        checks: list[Check] = []
        for path in (out / "signs.gpkg", out / "signs.geojson", out / "observations.geojson"):
            checks += gdal_checks(path)
        for path in (review / "review.gpkg", review / "review.geojson"):
            checks += gdal_checks(path)
        checks.append(qgis_check(out / "signs.gpkg", "signs", '"accuracy_m" > 0', work))
        checks.append(qgis_check(out / "signs.gpkg", "observations", '"bearing_deg" >= 0', work))
        statuses_in = "\"status\" IN ('SAME','CHANGED','NEW','WAY_TAGS')"
        checks.append(qgis_check(review / "review.geojson", None, statuses_in, work))
        checks += osmium_checks(out / "signs.osm", len(signs))
        checks += osmium_checks(review / "new-signs.osm", new_nodes)
        checks += [josm_validate(out / "signs.osm", work), josm_validate(review / "new-signs.osm", work)]
        checks.append(josm_open(out / "signs.osm", work))
        checks.append(rerun_check(out / "tour.rrd"))
    record = {
        "command": "python benchmarks/clients/check.py " + " ".join(sys.argv[1:]),
        "git_revision": git_revision(),
        "tour": str(args.tour),
        "expected_findings": expected,
        "findings": statuses,
        "versions": versions(),
        "checks": [asdict(c) for c in checks],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(record, indent=2) + "\n")
    (args.out / "results.md").write_text(markdown(record))
    print(markdown(record))
    return 1 if any(c.ok is False for c in checks) else 0


if __name__ == "__main__":
    raise SystemExit(main())
