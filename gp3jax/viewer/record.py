"""A recording of the viewer that opens without a server: one HTML file, the scene embedded as JSON, drawn by a
small canvas renderer written for it (no WebGL, no library, nothing fetched).

    write_html(viewer_scene, "plan.html")

The page shows what the live viewer shows: the shelf, the camera frusta, and per move (a slider) the cloud coloured
by object, the objects on the shelf, the object taken out with its approach corridor and the chosen viewpoint
highlighted, the target's marker; picking an object (the list, or a click near it) shows its ψ row and φ. Drag
turns the view, the wheel zooms.
"""

from __future__ import annotations

import html
import json
import os

from gp3jax.viewer.scene import ViewerScene, describe_move

PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>__TITLE__</title>
<style>
 body { margin: 0; font: 13px/1.4 sans-serif; display: flex; height: 100vh; overflow: hidden; background: #fff; }
 #view { flex: 1; position: relative; } canvas { width: 100%; height: 100%; display: block; cursor: grab; }
 #side { width: 340px; padding: 10px 14px; overflow-y: auto; border-left: 1px solid #ddd; background: #fafafa; }
 h1 { font-size: 14px; margin: 0 0 6px; } .muted { color: #666; } table { border-collapse: collapse; width: 100%; }
 td, th { text-align: left; padding: 2px 4px; border-bottom: 1px solid #eee; vertical-align: top; }
 input[type=range] { width: 100%; } select { width: 100%; } .row { margin: 8px 0; }
</style></head>
<body><div id="view"><canvas id="c"></canvas></div>
<div id="side"><h1 id="title"></h1><div id="outcome" class="muted"></div>
<div class="row">move <b id="mlabel"></b><input id="move" type="range" min="1" step="1" value="1"></div>
<div id="movetext" class="row"></div>
<div class="row">object <select id="obj"></select></div><div id="psi" class="row"></div>
<div class="muted row">drag: turn &middot; wheel: zoom &middot; click an object: its ψ row</div></div>
<script id="scene-data" type="application/json">__DATA__</script>
<script>
"use strict";
const S = JSON.parse(document.getElementById("scene-data").textContent);
const cv = document.getElementById("c"), ctx = cv.getContext("2d");
const $ = (id) => document.getElementById(id);
const cam = { az: -Math.PI / 2, el: 0.62, dist: 1.05, tx: 0, ty: S.shelf.depth * 0.5, tz: 0.06 };
let frame = 0, sel = S.target, projected = [];
const rgb = (c, a) => `rgba(${c[0]},${c[1]},${c[2]},${a === undefined ? 1 : a})`;
function basis() {
  const ce = Math.cos(cam.el), eye = [cam.tx + cam.dist * ce * Math.cos(cam.az),
    cam.ty + cam.dist * ce * Math.sin(cam.az), cam.tz + cam.dist * Math.sin(cam.el)];
  let f = [cam.tx - eye[0], cam.ty - eye[1], cam.tz - eye[2]];
  const n = Math.hypot(...f); f = f.map((v) => v / n);
  let r = [f[1], -f[0], 0]; const rn = Math.hypot(...r); r = r.map((v) => v / rn);
  const u = [r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0]];
  return { eye, f, r, u };
}
function project(B, p) {  // -> [x, y, depth] in canvas pixels
  const d = [p[0] - B.eye[0], p[1] - B.eye[1], p[2] - B.eye[2]];
  const z = d[0] * B.f[0] + d[1] * B.f[1] + d[2] * B.f[2];
  const x = d[0] * B.r[0] + d[1] * B.r[1] + d[2] * B.r[2], y = d[0] * B.u[0] + d[1] * B.u[1] + d[2] * B.u[2];
  const s = 0.9 * Math.min(cv.width, cv.height) / Math.max(z, 1e-3);
  return [cv.width / 2 + s * x, cv.height / 2 - s * y, z];
}
function boxCorners(b) {
  const out = [];
  for (const sx of [-1, 1]) for (const sy of [-1, 1]) for (const sz of [-1, 1])
    out.push([b.centre[0] + sx * b.size[0] / 2, b.centre[1] + sy * b.size[1] / 2, b.centre[2] + sz * b.size[2] / 2]);
  return out;
}
const BOX_FACES = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]];
function quatRot(q, v) {
  const [w, x, y, z] = q;
  const m = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]];
  return m.map((row) => row[0] * v[0] + row[1] * v[1] + row[2] * v[2]);
}
function frustum(c, scale) {  // apex and four far corners (OpenCV axes: z forward, y down)
  const h = Math.tan(c.fov / 2) * scale, w = h * c.aspect;
  const corners = [[-w, -h], [w, -h], [w, h], [-w, h]].map(([x, y]) => {
    const v = quatRot(c.wxyz, [x, y, scale]); return [c.position[0] + v[0], c.position[1] + v[1], c.position[2] + v[2]];
  });
  return [c.position, corners];
}
function draw() {
  const dpr = window.devicePixelRatio || 1, W = cv.clientWidth * dpr, H = cv.clientHeight * dpr;
  if (cv.width !== W || cv.height !== H) { cv.width = W; cv.height = H; }
  ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, W, H);
  const B = basis(), F = S.frames[frame], items = [];
  const poly = (pts, fill, stroke, a, lw) => {
    const P = pts.map((p) => project(B, p));
    items.push({ z: P.reduce((s, p) => s + p[2], 0) / P.length, kind: "poly", P, fill, stroke, a, lw });
  };
  const line = (p, q, col, lw) => {
    const P = [project(B, p), project(B, q)];
    items.push({ z: (P[0][2] + P[1][2]) / 2 - 1e-3, kind: "line", P, col, lw });
  };
  for (const b of S.shelf.boxes) {
    const c = boxCorners(b);
    for (const f of BOX_FACES) {
      if (b.name === "top") { for (let i = 0; i < 4; i++) line(c[f[i]], c[f[(i + 1) % 4]], rgb([140, 120, 90], 0.5), 1); }
      else poly(f.map((i) => c[i]), rgb(S.colours.shelf, b.name === "floor" ? 0.9 : 0.35), rgb([150, 130, 100], 0.6), 1, 1);
    }
  }
  S.cameras.forEach((c, k) => {
    const chosen = k === F.view, [apex, cs] = frustum(c, chosen ? 0.07 : 0.05);
    const col = chosen ? "rgb(255,140,0)" : "rgba(70,70,70,0.8)", lw = chosen ? 2.5 : 1;
    for (let i = 0; i < 4; i++) { line(apex, cs[i], col, lw); line(cs[i], cs[(i + 1) % 4], col, lw); }
    items.push({ z: project(B, apex)[2], kind: "text", P: [project(B, [apex[0], apex[1], apex[2] - 0.03])],
      text: (c.angle > 0 ? "+" : "") + c.angle.toFixed(0) + "°", col: "#444" });
  });
  const [z0, z1] = F.corridor_z, cor = F.corridor;
  poly(cor.map(([x, y]) => [x, y, z0]), "rgb(255,140,0)", "rgb(230,110,0)", 0.35, 1);
  poly(cor.map(([x, y]) => [x, y, z1]), "rgb(255,140,0)", "rgb(230,110,0)", 0.35, 1);
  projected = [];
  F.objects.forEach((o, j) => {
    if (!F.present[j]) return;
    const fp = o.footprint, top = fp.map(([x, y]) => [x, y, o.height]), moved = j === F.obj;
    const a = moved ? 0.75 : (j === sel ? 0.5 : 0.22);
    for (let i = 0; i < fp.length; i++) {
      const k = (i + 1) % fp.length;
      if (Math.hypot(fp[k][0] - fp[i][0], fp[k][1] - fp[i][1]) < 1e-9) continue;
      poly([[...fp[i], 0], [...fp[k], 0], [...fp[k], o.height], [...fp[i], o.height]], rgb(o.colour), null, a, 0);
    }
    poly(top, rgb(o.colour), j === sel ? "#000" : rgb(o.colour), Math.min(a + 0.2, 1), j === sel ? 2 : 1);
    const cx = fp.reduce((s, p) => s + p[0], 0) / fp.length, cy = fp.reduce((s, p) => s + p[1], 0) / fp.length;
    projected.push([j, project(B, [cx, cy, o.height / 2])]);
    if (j === S.target) {
      const m = project(B, [cx, cy, o.height + 0.03]);
      items.push({ z: m[2] - 0.5, kind: "marker", P: [m], text: "target" });
    }
    if (moved) items.push({ z: -1, kind: "text", P: [project(B, [cx, cy, o.height + 0.07])],
      text: `move ${F.index + 1}: ${j === S.target ? "grasp" : "take out"} ${j} from ${(F.angle > 0 ? "+" : "") + F.angle.toFixed(0)}°`, col: "#000" });
  });
  const xyz = F.cloud.xyz, ob = F.cloud.obj;
  for (let i = 0; i < xyz.length; i++) {
    const P = project(B, xyz[i]), c = ob[i] >= 0 && ob[i] < S.colours.objects.length ? S.colours.objects[ob[i]] : S.colours.background;
    items.push({ z: P[2], kind: "point", P: [P], col: rgb(c) });
  }
  items.sort((a, b) => b.z - a.z);
  const ps = Math.max(2, 0.004 * Math.min(W, H));
  for (const it of items) {
    if (it.kind === "point") { ctx.fillStyle = it.col; ctx.fillRect(it.P[0][0] - ps / 2, it.P[0][1] - ps / 2, ps, ps); }
    else if (it.kind === "line") { ctx.strokeStyle = it.col; ctx.lineWidth = it.lw; ctx.beginPath();
      ctx.moveTo(it.P[0][0], it.P[0][1]); ctx.lineTo(it.P[1][0], it.P[1][1]); ctx.stroke(); }
    else if (it.kind === "poly") { ctx.beginPath(); it.P.forEach((p, i) => i ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1]));
      ctx.closePath(); ctx.globalAlpha = it.a; ctx.fillStyle = it.fill; ctx.fill(); ctx.globalAlpha = 1;
      if (it.stroke && it.lw) { ctx.strokeStyle = it.stroke; ctx.lineWidth = it.lw; ctx.stroke(); } }
    else if (it.kind === "marker") { ctx.fillStyle = "rgb(214,39,40)"; ctx.beginPath();
      ctx.arc(it.P[0][0], it.P[0][1], 6, 0, 2 * Math.PI); ctx.fill(); ctx.font = "12px sans-serif";
      ctx.fillText(it.text, it.P[0][0] + 9, it.P[0][1] + 4); }
    else if (it.kind === "text") { ctx.fillStyle = it.col; ctx.font = "12px sans-serif"; ctx.textAlign = "center";
      ctx.fillText(it.text, it.P[0][0], it.P[0][1]); ctx.textAlign = "start"; }
  }
}
function esc(s) { return String(s).replace(/[&<>]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;" })[c]); }
function showRow() {
  const F = S.frames[frame];
  if (!F.rows) { $("psi").textContent = "No ψ/φ readout at this move."; return; }
  const r = F.rows[sel], name = r.target ? "The target" : `Object ${r.object}`;
  if (!r.present) { $("psi").innerHTML = `<b>${name}</b> (${esc(r.kind)}) is no longer on the shelf.`; return; }
  const per = {};
  for (const b of r.blocked_by) (per[b.viewpoint] = per[b.viewpoint] || []).push(
    (b.object === r.object ? "cannot be grasped at this angle" : b.object) + ` (ψ ${b.score.toFixed(2)})`);
  let h = `<b>${name}</b> (${esc(r.kind)}): ${r.prehensile ? "prehensile" : "not prehensile"}, φ = ${r.phi.toFixed(3)}`
    + ` <span class="muted">(ψ from the ${esc(r.source)}, pass mark ${r.threshold.toFixed(2)})</span>`
    + "<table><tr><th>viewpoint</th><th>blocked by</th></tr>";
  S.cameras.forEach((c, k) => { h += `<tr><td>${(c.angle > 0 ? "+" : "") + c.angle.toFixed(0)}°</td><td>${per[k] ? per[k].join(", ") : "free"}</td></tr>`; });
  $("psi").innerHTML = h + "</table>";
}
function show(i) {
  frame = i; $("move").value = i + 1; $("mlabel").textContent = `${i + 1} of ${S.frames.length}`;
  $("movetext").innerHTML = S.frames[i].text; showRow(); draw();
}
$("title").textContent = S.title;
$("outcome").textContent = Object.entries(S.outcome).filter(([, v]) => v !== null).map(([k, v]) => `${k} ${v}`).join(", ");
$("move").max = S.frames.length; $("move").disabled = S.frames.length < 2;
$("move").addEventListener("input", (e) => show(parseInt(e.target.value, 10) - 1));
S.frames[0].objects.forEach((o, j) => { const op = document.createElement("option"); op.value = j;
  op.textContent = `${j}: ${o.kind}${j === S.target ? " (target)" : ""}`; $("obj").appendChild(op); });
$("obj").value = S.target;
$("obj").addEventListener("change", (e) => { sel = parseInt(e.target.value, 10); showRow(); draw(); });
let drag = null, moved = false;
cv.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY, cam.az, cam.el]; moved = false; });
window.addEventListener("mouseup", (e) => {
  if (drag && !moved) {
    const dpr = window.devicePixelRatio || 1, r = cv.getBoundingClientRect();
    const x = (e.clientX - r.left) * dpr, y = (e.clientY - r.top) * dpr;
    let best = null, bd = 40 * dpr;
    for (const [j, p] of projected) { const d = Math.hypot(p[0] - x, p[1] - y); if (d < bd) { bd = d; best = j; } }
    if (best !== null) { sel = best; $("obj").value = best; showRow(); draw(); }
  }
  drag = null;
});
window.addEventListener("mousemove", (e) => {
  if (!drag) return; const dx = e.clientX - drag[0], dy = e.clientY - drag[1];
  if (Math.abs(dx) + Math.abs(dy) > 3) moved = true;
  cam.az = drag[2] - dx * 0.008; cam.el = Math.max(-0.2, Math.min(1.5, drag[3] + dy * 0.008)); draw();
});
cv.addEventListener("wheel", (e) => { e.preventDefault(); cam.dist = Math.max(0.2, Math.min(4, cam.dist * Math.exp(e.deltaY * 0.001))); draw(); }, { passive: false });
window.addEventListener("resize", draw);
show(0);
</script></body></html>
"""


def _move_html(vs: ViewerScene, i: int) -> str:
    text = html.escape(describe_move(vs, i))
    parts = text.split("**")
    text = "".join(f"<b>{p}</b>" if k % 2 else p for k, p in enumerate(parts))
    return text.replace("  \n", "<br>")


def page(vs: ViewerScene) -> str:
    """The recording as one HTML document (the scene's data embedded)."""
    data = vs.to_dict()
    for i, f in enumerate(data["frames"]):
        f["text"] = _move_html(vs, i)
    # `</` cannot end the script element early once escaped; the JSON parser reads `<\\/` as `</`.
    blob = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    return PAGE.replace("__TITLE__", html.escape(vs.title)).replace("__DATA__", blob)


def write_html(vs: ViewerScene, path: str) -> str:
    """Write the recording to `path` (folders made as needed) and return the path."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        f.write(page(vs))
    return path
