"""``recon report DIR -o report.html``: one self-contained HTML page of a benchmark or
training run folder, to open from disk in a browser.

What goes in (found under DIR, at most ``max_depth`` folders down):

* every benchmark record (a ``*.json`` with a ``"benchmark"`` key): its settings, its
  ``summary`` (each metric's mean, median and standard error) and its per-image ``rows``;
* every training run (``metrics.jsonl``): its loss and validation curves, drawn here;
* every chart (``*.png``), inlined;
* the meshes a benchmark kept (``meshes/<scan>_<view>.ply``, ``recon bench digitize
  --keep-meshes``) beside their ground-truth scans, in an interactive 3D viewer: orbit
  (drag), zoom (wheel), prediction / ground truth / side by side, shaded or coloured by
  the distance to the other surface (accuracy on the prediction, completeness on the
  truth; blue 0 to red ``error_max_cm``).

Nothing is fetched when the page opens: the viewer is a small WebGL 2 program written
here (:data:`_VIEWER_JS`), the meshes are base64 in the page (decimated to
``max_faces``), the charts are data URIs.
"""

from __future__ import annotations

import base64
import html
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from recon.errors import InputError

__all__ = ["ReportConfig", "run_report", "collect", "build_report", "flatten_summary", "row_columns"]


@dataclass
class ReportConfig:
    source: Path = field(metadata={"help": "a benchmark or training-run folder (or a folder of them)",
                                   "positional": True, "metavar": "RUN_OR_BENCH_DIR"})
    output: Path = field(metadata={"help": "the HTML file to write", "aliases": ("-o",)})
    title: Optional[str] = field(default=None, metadata={"help": "the page's title (default: the folder's name)"})
    meshes: int = field(default=8, metadata={"help": "at most this many kept meshes in the viewer (the best and the "
                                                     "worst by Chamfer first)"})
    max_faces: int = field(default=20000, metadata={"help": "each mesh is decimated to at most this many faces for "
                                                            "the page"})
    error_max_cm: float = field(default=5.0, metadata={"help": "the distance (cm) the heatmap colours red"})
    max_rows: int = field(default=500, metadata={"help": "rows of a record's per-image table shown"})
    max_depth: int = field(default=3, metadata={"help": "how many folders down DIR is searched"})
    force: bool = field(default=False, metadata={"help": "overwrite an existing output"})

    def validate(self) -> None:
        if not self.source.is_dir():
            raise InputError(f"report source {self.source}: no such folder (expected a benchmark or run folder)")
        for name in ("meshes", "max_rows", "max_depth"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise InputError(f"{name}: expected a count >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.max_faces, int) or self.max_faces < 100:
            raise InputError(f"max_faces: expected at least 100, got {self.max_faces!r}")
        if not (self.error_max_cm > 0 and math.isfinite(self.error_max_cm)):
            raise InputError(f"error_max_cm: expected a positive number of cm, got {self.error_max_cm!r}")
        if self.output.suffix.lower() not in (".html", ".htm"):
            raise InputError(f"-o {self.output}: expected an .html file")


# --------------------------------------------------------------------------------------
# What is in the folder
# --------------------------------------------------------------------------------------


@dataclass
class Found:
    records: list[tuple[Path, dict]] = field(default_factory=list)
    runs: list[tuple[Path, list[dict]]] = field(default_factory=list)
    charts: list[Path] = field(default_factory=list)
    meshes: list[dict] = field(default_factory=list)  # {name, prediction, truth, row, record}


def _walk(root: Path, max_depth: int):
    stack = [(root, 0)]
    while stack:
        folder, depth = stack.pop()
        try:
            entries = sorted(folder.iterdir())
        except OSError:
            continue
        for p in entries:
            if p.is_dir() and not p.name.startswith(".") and depth < max_depth:
                stack.append((p, depth + 1))
            elif p.is_file():
                yield p


def collect(root: Path, max_depth: int = 3) -> Found:
    """The records, runs, charts and kept meshes under ``root`` (module doc). A JSON file
    that does not parse, or a metrics line that does not, is skipped with a note."""
    found = Found()
    for p in _walk(Path(root), max_depth):
        if p.suffix == ".json":
            try:
                data = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                print(f"note: skipped {p}: not readable JSON ({exc})", file=sys.stderr)
                continue
            if isinstance(data, dict) and isinstance(data.get("benchmark"), str):
                found.records.append((p, data))
        elif p.name == "metrics.jsonl":
            lines = []
            for i, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines()):
                try:
                    lines.append(json.loads(line))
                except json.JSONDecodeError:
                    print(f"note: {p}: line {i + 1} is not JSON; skipped", file=sys.stderr)
            found.runs.append((p.parent, lines))
        elif p.suffix.lower() == ".png" and p.parent.name != "meshes":
            found.charts.append(p)
    for path, record in found.records:
        found.meshes += _kept_meshes(path, record)
    return found


def _kept_meshes(path: Path, record: dict) -> list[dict]:
    folder = path.parent / "meshes"
    rows = record.get("rows")
    if not folder.is_dir() or not isinstance(rows, list):
        return []
    views = Path(record["views"]) if isinstance(record.get("views"), str) else None
    out = []
    for row in rows:
        if not isinstance(row, dict) or "scan" not in row or "view" not in row:
            continue
        mesh = folder / f"{row['scan']}_{row['view']}.ply"
        if not mesh.is_file():
            continue
        truth = Path(row["gt"]) if isinstance(row.get("gt"), str) else (
            views / str(row["scan"]) / "scan.ply" if views is not None else None)
        out.append({"name": f"{row['scan']} {row['view']}", "prediction": mesh,
                    "truth": truth if truth is not None and truth.is_file() else None, "row": row,
                    "record": str(path)})
    return out


# --------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------


def _is_stat(v: Any) -> bool:
    return isinstance(v, dict) and "mean" in v and all(isinstance(x, (int, float)) or x is None for x in v.values())


def flatten_summary(summary: dict, prefix: str = "", depth: int = 0) -> list[tuple[str, dict]]:
    """``[(key, {"mean", "median", "sem"} or {"value"})]``: a record's summary with
    nested groups joined by dots (``fscore.1.0``, ``by_pose.walk.chamfer_cm``)."""
    out: list[tuple[str, dict]] = []
    for k, v in summary.items():
        key = f"{prefix}{k}"
        if _is_stat(v):
            out.append((key, {s: v.get(s) for s in ("mean", "median", "sem")}))
        elif isinstance(v, bool):
            out.append((key, {"value": v}))
        elif isinstance(v, (int, float, str)) or v is None:
            out.append((key, {"value": v}))
        elif isinstance(v, dict) and depth < 4:
            out += flatten_summary(v, f"{key}.", depth + 1)
    return out


def row_columns(rows: list[dict]) -> list[str]:
    """The columns of a per-image table: every scalar field of the rows, and the scalar
    fields of their dict fields (``fscore.1.0``), in first-seen order."""
    cols: dict[str, None] = {}
    for r in rows:
        for k, v in r.items():
            if isinstance(v, (int, float, str, bool)) or v is None:
                cols.setdefault(k)
            elif isinstance(v, dict):
                for k2, v2 in v.items():
                    if isinstance(v2, (int, float, str, bool)):
                        cols.setdefault(f"{k}.{k2}")
    return list(cols)


def _cell(row: dict, col: str) -> Any:
    if col in row:
        return row[col]
    head, _, tail = col.partition(".")
    inner = row.get(head)
    return inner.get(tail) if isinstance(inner, dict) else None


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.4g}"
    return str(v)


def _num_attr(v: Any) -> str:
    return f' data-value="{html.escape(repr(v))}"' if isinstance(v, (int, float)) and not isinstance(v, bool) else ""


def _summary_table(summary: dict, table_id: str) -> str:
    rows = flatten_summary(summary)
    body = []
    for key, stats in rows:
        if "value" in stats:
            cells = f'<td colspan="3" data-key="{html.escape(key)}"{_num_attr(stats["value"])}>{html.escape(_fmt(stats["value"]))}</td>'
        else:
            cells = "".join(f'<td data-key="{html.escape(key)}.{s}"{_num_attr(stats[s])}>{html.escape(_fmt(stats[s]))}</td>'
                            for s in ("mean", "median", "sem"))
        body.append(f"<tr><th>{html.escape(key)}</th>{cells}</tr>")
    return (f'<table class="summary" id="{table_id}"><thead><tr><th>metric</th><th>mean</th><th>median</th>'
            f'<th>s.e.</th></tr></thead><tbody>{"".join(body)}</tbody></table>')


def _rows_table(rows: list[dict], table_id: str, max_rows: int) -> str:
    rows = [r for r in rows if isinstance(r, dict)]
    if not rows:
        return ""
    cols = row_columns(rows)
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = []
    for r in rows[:max_rows]:
        body.append("<tr>" + "".join(f'<td data-key="{html.escape(c)}"{_num_attr(_cell(r, c))}>'
                                     f"{html.escape(_fmt(_cell(r, c)))}</td>" for c in cols) + "</tr>")
    more = f"<p>{len(rows) - max_rows} more rows are in the JSON.</p>" if len(rows) > max_rows else ""
    return (f'<details><summary>per image ({len(rows)} rows)</summary><div class="scroll">'
            f'<table class="rows" id="{table_id}"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody>'
            f"</table></div>{more}</details>")


def _settings(record: dict) -> str:
    items = [(k, v) for k, v in record.items() if k not in ("summary", "rows", "benchmark")
             and (isinstance(v, (str, int, float, bool)) or v is None)]
    if not items:
        return ""
    return "<dl class=\"settings\">" + "".join(f"<dt>{html.escape(k)}</dt><dd>{html.escape(_fmt(v))}</dd>"
                                               for k, v in items) + "</dl>"


# --------------------------------------------------------------------------------------
# Charts and runs
# --------------------------------------------------------------------------------------


def _png_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _run_chart(lines: list[dict]) -> bytes | None:
    """A PNG of a run's training loss and validation scores against steps, or None."""
    train = [(d["step"], d["loss"]) for d in lines if d.get("event") == "train" and isinstance(d.get("loss"), (int, float))]
    val = [d for d in lines if d.get("event") == "val"]
    if not train and not val:
        return None
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({k for d in val for k, v in d.items() if isinstance(v, (int, float)) and k not in ("step", "seconds")})
    n = 1 + min(len(keys), 5)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 2.6), dpi=90, squeeze=False)
    ax = axes[0, 0]
    if train:
        s, l = zip(*train)
        ax.plot(s, l, lw=1)
    ax.set_title("training loss", fontsize=9)
    ax.set_xlabel("step", fontsize=8)
    for ax, k in zip(axes[0, 1:], keys[:5]):
        pts = [(d["step"], d[k]) for d in val if isinstance(d.get(k), (int, float))]
        if pts:
            s, v = zip(*pts)
            ax.plot(s, v, "o-", ms=3)
        ax.set_title(k, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


# --------------------------------------------------------------------------------------
# Meshes
# --------------------------------------------------------------------------------------


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _mesh_payload(item: dict, max_faces: int) -> dict | None:
    """The viewer's data of one kept mesh: decimated prediction and truth (float32
    vertices, uint32 faces, base64) and each one's per-vertex distance (cm, float32) to
    the other's full-resolution surface."""
    from recon.errors import ReconError
    from recon.io import read_mesh
    from recon.meshquery import MeshQuery
    from recon.post import decimate

    try:
        pred = read_mesh(item["prediction"])
        truth = read_mesh(item["truth"]) if item["truth"] is not None else None
    except ReconError as exc:
        print(f"note: mesh {item['prediction']} left out of the viewer: {exc}", file=sys.stderr)
        return None
    if len(pred.faces) == 0:
        return None
    out: dict[str, Any] = {"name": item["name"], "record": item["record"],
                           "chamfer_cm": item["row"].get("chamfer_cm")}
    meshes = {"prediction": pred, **({"truth": truth} if truth is not None and len(truth.faces) else {})}
    queries = {k: MeshQuery.from_trimesh(m, name=k) for k, m in meshes.items()}
    for k, m in meshes.items():
        small = m if len(m.faces) <= max_faces else decimate(m, max_faces)[0]
        v = np.asarray(small.vertices, np.float32)
        entry = {"vertices": _b64(v), "faces": _b64(np.asarray(small.faces, np.uint32)), "count": int(len(small.faces))}
        other = "truth" if k == "prediction" else "prediction"
        if other in queries:
            entry["error_cm"] = _b64((queries[other].distance(v.astype(np.float64)) * 100).astype(np.float32))
        out[k] = entry
    return out


def _pick_meshes(items: list[dict], count: int) -> list[dict]:
    """The best and worst by Chamfer first (alternating), then the rest in order."""
    scored = sorted((i for i in items if isinstance(i["row"].get("chamfer_cm"), (int, float))),
                    key=lambda i: i["row"]["chamfer_cm"])
    picked: list[dict] = []
    lo, hi = 0, len(scored) - 1
    while lo <= hi and len(picked) < count:
        picked.append(scored[lo])
        if hi != lo and len(picked) < count:
            picked.append(scored[hi])
        lo, hi = lo + 1, hi - 1
    rest = [i for i in items if i not in picked]
    return (picked + rest)[:count]


# --------------------------------------------------------------------------------------
# The page
# --------------------------------------------------------------------------------------


def build_report(cfg: ReportConfig, found: Found) -> str:
    """The page's HTML (one string, nothing external)."""
    title = cfg.title or cfg.source.resolve().name
    parts = [f"<h1>{html.escape(title)}</h1>",
             f'<p class="meta">{html.escape(str(cfg.source))}: {len(found.records)} benchmark record(s), '
             f"{len(found.runs)} training run(s), {len(found.charts)} chart(s), {len(found.meshes)} kept mesh(es)</p>"]
    payloads = []
    if found.meshes and cfg.meshes:
        for item in _pick_meshes(found.meshes, cfg.meshes):
            p = _mesh_payload(item, cfg.max_faces)
            if p is not None:
                payloads.append(p)
    if payloads:
        parts.append(_VIEWER_HTML)
    for i, (path, record) in enumerate(found.records):
        rel = _rel(path, cfg.source)
        parts.append(f'<section class="record" id="record-{i}"><h2>{html.escape(record["benchmark"])} '
                     f'<small>{html.escape(rel)}</small></h2>')
        if isinstance(record.get("metrics_definition"), str):
            parts.append(f"<p class=\"defs\">{html.escape(record['metrics_definition'])}</p>")
        parts.append(_settings(record))
        if isinstance(record.get("summary"), dict):
            parts.append(_summary_table(record["summary"], f"summary-{i}"))
        if isinstance(record.get("rows"), list):
            parts.append(_rows_table(record["rows"], f"rows-{i}", cfg.max_rows))
        parts.append("</section>")
    for i, (folder, lines) in enumerate(found.runs):
        chart = _run_chart(lines)
        last_val = next((d for d in reversed(lines) if d.get("event") == "val"), None)
        parts.append(f'<section class="run" id="run-{i}"><h2>training run <small>{html.escape(_rel(folder, cfg.source))}'
                     f"</small></h2>")
        if chart is not None:
            parts.append(f'<img alt="training curves" src="{_png_uri(chart)}">')
        if last_val:
            parts.append(_summary_table({k: v for k, v in last_val.items() if k != "event"}, f"run-val-{i}"))
        parts.append("</section>")
    if found.charts:
        parts.append('<section class="charts"><h2>charts</h2>')
        for p in found.charts:
            parts.append(f'<figure><img alt="{html.escape(p.name)}" src="{_png_uri(p.read_bytes())}">'
                         f"<figcaption>{html.escape(_rel(p, cfg.source))}</figcaption></figure>")
        parts.append("</section>")
    data = json.dumps({"meshes": payloads, "errorMaxCm": cfg.error_max_cm}).replace("</", "<\\/")
    return (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{_CSS}</style></head><body>{''.join(parts)}"
            f'<script type="application/json" id="report-data">{data}</script>'
            f"<script>{_VIEWER_JS}</script></body></html>")


def _rel(path: Path, root: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(root).resolve()))
    except ValueError:
        return str(path)


def run_report(cfg: ReportConfig) -> int:
    from recon.io import check_output_path

    cfg.validate()
    out = check_output_path(cfg.output, force=cfg.force, suffixes=(".html", ".htm"))
    found = collect(cfg.source, cfg.max_depth)
    if not (found.records or found.runs or found.charts):
        raise InputError(f"report source {cfg.source}: no benchmark record (*.json with a \"benchmark\" key), training "
                         f"run (metrics.jsonl) or chart (*.png) within {cfg.max_depth} folders")
    page = build_report(cfg, found)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(out)
    print(f"wrote {out} ({len(page) / 1e6:.1f} MB): {len(found.records)} record(s), {len(found.runs)} run(s), "
          f"{len(found.charts)} chart(s), {min(len(found.meshes), cfg.meshes)} mesh(es) in the viewer; open it in a "
          f"browser (nothing is fetched)")
    return 0


_CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:1.5em auto;max-width:1200px;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.6em}
h2 small{color:#777;font-weight:normal;font-size:.8em}.meta,.defs{color:#555}
table{border-collapse:collapse;margin:.5em 0;font-variant-numeric:tabular-nums}
td,th{border:1px solid #ddd;padding:2px 8px;text-align:right}th{background:#f6f6f6;text-align:left}
.scroll{max-height:420px;overflow:auto}dl.settings{display:grid;grid-template-columns:max-content auto;gap:0 1em;
color:#444}dl.settings dt{font-weight:600}dl.settings dd{margin:0}
#viewer{display:flex;gap:1em;align-items:flex-start}#viewer canvas{border:1px solid #ccc;background:#fff;
touch-action:none;cursor:grab}#viewer .controls{display:flex;flex-direction:column;gap:.5em;min-width:14em}
.legend{height:12px;background:linear-gradient(90deg,#30123b,#4686fb,#1ae4b6,#a2fc3c,#fabe39,#e4460a,#7a0403)}
figure{display:inline-block;margin:.5em}figure img,section img{max-width:100%}
"""

_VIEWER_HTML = """
<section id="viewer-section"><h2>meshes</h2>
<div id="viewer"><canvas id="viewer-canvas" width="640" height="640"></canvas>
<div class="controls">
<label>mesh <select id="viewer-mesh"></select></label>
<fieldset><legend>show</legend>
<label><input type="radio" name="viewer-show" value="prediction" checked> prediction</label><br>
<label><input type="radio" name="viewer-show" value="truth"> ground truth</label><br>
<label><input type="radio" name="viewer-show" value="both"> side by side</label></fieldset>
<fieldset><legend>colour</legend>
<label><input type="radio" name="viewer-color" value="error" checked> distance to the other surface</label><br>
<label><input type="radio" name="viewer-color" value="shaded"> shaded</label>
<div class="legend"></div><div><span>0</span> <span style="float:right" id="viewer-max"></span></div></fieldset>
<p id="viewer-info"></p>
<p class="meta">drag: orbit · wheel: zoom · double-click: reset</p>
</div></div></section>
"""

# A small WebGL 2 viewer: per-vertex normals computed here, a head light, a turbo-like
# colour map of the distances. window.reconViewer exposes its state to tests.
_VIEWER_JS = r"""
(function(){
'use strict';
const data = JSON.parse(document.getElementById('report-data').textContent);
const state = {ready:false, draws:0, yaw:0.6, pitch:0.25, zoom:1, error:null};
window.reconViewer = state;
if (!data.meshes.length) { state.ready = true; return; }
const canvas = document.getElementById('viewer-canvas');
const gl = canvas.getContext('webgl2', {preserveDrawingBuffer:true, antialias:true});
const info = document.getElementById('viewer-info');
if (!gl) { info.textContent = 'This browser has no WebGL 2: the meshes cannot be drawn.'; state.error = 'no webgl2';
  state.ready = true; return; }
function decode(b64, Type){ const s = atob(b64); const u = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i); return new Type(u.buffer); }
function normals(v, f){ const n = new Float32Array(v.length);
  for (let i = 0; i < f.length; i += 3){ const a=f[i]*3, b=f[i+1]*3, c=f[i+2]*3;
    const ux=v[b]-v[a], uy=v[b+1]-v[a+1], uz=v[b+2]-v[a+2], wx=v[c]-v[a], wy=v[c+1]-v[a+1], wz=v[c+2]-v[a+2];
    const nx=uy*wz-uz*wy, ny=uz*wx-ux*wz, nz=ux*wy-uy*wx;
    for (const k of [a,b,c]){ n[k]+=nx; n[k+1]+=ny; n[k+2]+=nz; } }
  for (let i = 0; i < n.length; i += 3){ const l = Math.hypot(n[i],n[i+1],n[i+2]) || 1; n[i]/=l; n[i+1]/=l; n[i+2]/=l; }
  return n; }
function turbo(t){ const stops=[[48,18,59],[70,134,251],[26,228,182],[162,252,60],[250,190,57],[228,70,10],[122,4,3]];
  t = Math.min(1, Math.max(0, t)) * (stops.length - 1); const i = Math.min(stops.length - 2, Math.floor(t)), u = t - i;
  return stops[i].map((c, k) => (c + (stops[i+1][k] - c) * u) / 255); }
const vs = `#version 300 es
in vec3 pos; in vec3 nrm; in vec3 col; uniform mat4 mvp; uniform mat3 rot; out vec3 vcol; out vec3 vn;
void main(){ gl_Position = mvp * vec4(pos, 1.0); vn = rot * nrm; vcol = col; }`;
const fs = `#version 300 es
precision mediump float; in vec3 vcol; in vec3 vn; out vec4 outColor;
void main(){ float l = 0.25 + 0.75 * abs(normalize(vn).z); outColor = vec4(vcol * l, 1.0); }`;
function shader(type, src){ const s = gl.createShader(type); gl.shaderSource(s, src); gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s)); return s; }
const prog = gl.createProgram(); gl.attachShader(prog, shader(gl.VERTEX_SHADER, vs));
gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, fs)); gl.linkProgram(prog);
if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
const loc = {pos: gl.getAttribLocation(prog, 'pos'), nrm: gl.getAttribLocation(prog, 'nrm'),
  col: gl.getAttribLocation(prog, 'col'), mvp: gl.getUniformLocation(prog, 'mvp'), rot: gl.getUniformLocation(prog, 'rot')};
function buffer(target, arr){ const b = gl.createBuffer(); gl.bindBuffer(target, b); gl.bufferData(target, arr, gl.STATIC_DRAW); return b; }
const base = {prediction:[0.55,0.72,0.92], truth:[0.78,0.78,0.78]};
const cache = {};
function part(mi, which){ const key = mi + which; if (cache[key]) return cache[key];
  const m = data.meshes[mi][which]; if (!m) return null;
  const v = decode(m.vertices, Float32Array), f = decode(m.faces, Uint32Array), n = normals(v, f);
  const err = m.error_cm ? decode(m.error_cm, Float32Array) : null;
  const colors = {shaded: new Float32Array(v.length), error: new Float32Array(v.length)};
  for (let i = 0; i < v.length / 3; i++){ const e = err ? turbo(err[i] / data.errorMaxCm) : base[which];
    colors.error.set(e, 3*i); colors.shaded.set(base[which], 3*i); }
  let lo = [Infinity,Infinity,Infinity], hi = [-Infinity,-Infinity,-Infinity];
  for (let i = 0; i < v.length; i += 3) for (let k = 0; k < 3; k++){ lo[k] = Math.min(lo[k], v[i+k]); hi[k] = Math.max(hi[k], v[i+k]); }
  const vao = gl.createVertexArray(); gl.bindVertexArray(vao);
  for (const [l, arr] of [[loc.pos, v], [loc.nrm, n]]){ buffer(gl.ARRAY_BUFFER, arr); gl.enableVertexAttribArray(l);
    gl.vertexAttribPointer(l, 3, gl.FLOAT, false, 0, 0); }
  const colBuf = {shaded: buffer(gl.ARRAY_BUFFER, colors.shaded), error: buffer(gl.ARRAY_BUFFER, colors.error)};
  buffer(gl.ELEMENT_ARRAY_BUFFER, f); gl.bindVertexArray(null);
  return cache[key] = {vao, colBuf, count: f.length, lo, hi}; }
function mul(a, b){ const o = new Float32Array(16); for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++){ let s = 0;
  for (let k = 0; k < 4; k++) s += a[k*4+j] * b[i*4+k]; o[i*4+j] = s; } return o; }
const sel = document.getElementById('viewer-mesh');
data.meshes.forEach((m, i) => { const o = document.createElement('option'); o.value = i;
  o.textContent = m.name + (m.chamfer_cm != null ? ' (Chamfer ' + m.chamfer_cm.toFixed(2) + ' cm)' : ''); sel.appendChild(o); });
document.getElementById('viewer-max').textContent = data.errorMaxCm + ' cm';
function option(name){ return document.querySelector('input[name="' + name + '"]:checked').value; }
function draw(){
  const mi = +sel.value, show = option('viewer-show'), color = option('viewer-color');
  const names = show === 'both' ? ['prediction', 'truth'] : [show];
  const parts = names.map(w => [w, part(mi, w)]).filter(p => p[1]);
  gl.viewport(0, 0, canvas.width, canvas.height); gl.clearColor(1, 1, 1, 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT); gl.enable(gl.DEPTH_TEST);
  if (!parts.length){ info.textContent = 'this mesh has no ' + show; state.draws++; return; }
  let lo = [Infinity,Infinity,Infinity], hi = [-Infinity,-Infinity,-Infinity];
  for (const [, p] of parts) for (let k = 0; k < 3; k++){ lo[k] = Math.min(lo[k], p.lo[k]); hi[k] = Math.max(hi[k], p.hi[k]); }
  const width = parts.length > 1 ? Math.max(...parts.map(([, p]) => p.hi[0] - p.lo[0])) * 1.1 : 0;
  const c = [(lo[0]+hi[0])/2 + width/2 * (parts.length - 1), (lo[1]+hi[1])/2, (lo[2]+hi[2])/2];
  const radius = Math.max(1e-6, Math.hypot(hi[0]-lo[0] + width * (parts.length - 1), hi[1]-lo[1], hi[2]-lo[2]) / 2);
  const cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
  // world -> view: yaw about y, then pitch about x (column-major)
  const r = [cy, sp*sy, -cp*sy, 0,  0, cp, sp, 0,  sy, -sp*cy, cp*cy, 0,  0, 0, 0, 1];
  const dist = 2.6 * radius / state.zoom, f = 1 / Math.tan(0.35), near = Math.max(1e-3, dist - 2*radius), far = dist + 2*radius;
  const proj = [f, 0, 0, 0,  0, f, 0, 0,  0, 0, (far+near)/(near-far), -1,  0, 0, 2*far*near/(near-far), 0];
  const gl3 = new Float32Array([r[0], r[1], r[2], r[4], r[5], r[6], r[8], r[9], r[10]]);
  gl.useProgram(prog); gl.uniformMatrix3fv(loc.rot, false, gl3);
  parts.forEach(([w, p], i) => {
    const shift = i * width;
    const t = [1,0,0,0, 0,1,0,0, 0,0,1,0, -c[0] + shift, -c[1], -c[2], 1];
    const back = [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,-dist,1];
    gl.uniformMatrix4fv(loc.mvp, false, mul(proj, mul(back, mul(r, t))));
    gl.bindVertexArray(p.vao); gl.bindBuffer(gl.ARRAY_BUFFER, p.colBuf[color]); gl.enableVertexAttribArray(loc.col);
    gl.vertexAttribPointer(loc.col, 3, gl.FLOAT, false, 0, 0);
    gl.drawElements(gl.TRIANGLES, p.count, gl.UNSIGNED_INT, 0); gl.bindVertexArray(null); });
  const m = data.meshes[mi];
  info.textContent = names.join(' and ') + ': ' + parts.map(([w, p]) => (p.count / 3) + ' faces').join(', ');
  state.draws++; }
let drag = null;
canvas.addEventListener('pointerdown', e => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
canvas.addEventListener('pointermove', e => { if (!drag) return; state.yaw += (e.clientX - drag[0]) * 0.01;
  state.pitch = Math.max(-1.5, Math.min(1.5, state.pitch + (e.clientY - drag[1]) * 0.01)); drag = [e.clientX, e.clientY]; draw(); });
canvas.addEventListener('pointerup', () => { drag = null; });
canvas.addEventListener('wheel', e => { e.preventDefault(); state.zoom = Math.max(0.3, Math.min(8, state.zoom * Math.exp(-e.deltaY * 0.001))); draw(); }, {passive:false});
canvas.addEventListener('dblclick', () => { state.yaw = 0.6; state.pitch = 0.25; state.zoom = 1; draw(); });
sel.addEventListener('change', draw);
document.querySelectorAll('input[name="viewer-show"], input[name="viewer-color"]').forEach(i => i.addEventListener('change', draw));
state.draw = draw;
try { draw(); } catch (e) { state.error = String(e); info.textContent = 'viewer error: ' + e; throw e; }
state.ready = true;
})();
"""
