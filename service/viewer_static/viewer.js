// The IGSF web viewer (served at /viewer). No framework, no network beyond this service:
// plotly.min.js comes from the service itself (the Python plotly package's bundle).
//
// Conventions (docs/design.md §2): a pose is [x, y, z, qw, qx, qy, qz], metres, scalar-first
// quaternion, in the frame of the cloud sent; grasp frame +z = approach, +x = closing;
// the hand base sits HAND_DEPTH behind the grasp centre along z (another gripper's: its
// base_to_centre, from GET /v1/grippers).
//
// URL query presets: example, task, mode, model, gripper, num_grasps, shown, refine=0|1,
// autorun=1.
"use strict";

(function () {
  const HAND_DEPTH = 0.1034;     // grasp centre in front of the hand base (m)
  const FINGER_JOINT_Z = 0.0584; // palm (finger joints) in front of the hand base (m)
  const PAD_HALF_LENGTH = 0.01;  // finger tips this far beyond the grasp centre (m)
  const MAX_OPENING = 0.08;      // m
  const MIN_POINTS = 64;

  const $ = (id) => document.getElementById(id);
  const state = { cloud: null, cloudName: "", response: null, selected: 0, tasks: {},
                  grippers: {}, busy: false };
  /** The outline's dimensions (m) of the gripper an answer was planned for: the Panda's
   *  constants, or those of a description from GET /v1/grippers. */
  function outlineDims(name) {
    const d = state.grippers[name];
    if (!name || name === "panda" || !d) {
      return { depth: HAND_DEPTH, palmZ: FINGER_JOINT_Z - HAND_DEPTH, tipZ: PAD_HALF_LENGTH,
               maxOpening: MAX_OPENING };
    }
    return { depth: d.base_to_centre, palmZ: d.palm[2] - d.base_to_centre,
             tipZ: d.palm[2] + d.finger_length - d.base_to_centre, maxOpening: d.max_opening };
  }

  // ------------------------------------------------------------------ geometry
  /** Rotation matrix (rows) of a scalar-first unit quaternion [w, x, y, z]. */
  function quatToMatrix(w, x, y, z) {
    const n = Math.hypot(w, x, y, z) || 1;
    w /= n; x /= n; y /= n; z /= n;
    return [
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ];
  }

  /** The gripper outline of one grasp as polylines in the cloud frame: [[base, palm],
   *  [left tip, left palm, right palm, right tip]], each point [x, y, z]; ``dims`` from
   *  outlineDims (default: the Panda's). */
  function gripperLines(pose, width, dims) {
    const { depth, palmZ, tipZ, maxOpening } = dims || outlineDims("panda");
    const R = quatToMatrix(pose[3], pose[4], pose[5], pose[6]);
    const half = Math.min(Math.max(width, 0), maxOpening) / 2;
    const at = (gx, gy, gz) => [0, 1, 2].map(
      (i) => pose[i] + R[i][0] * gx + R[i][1] * gy + R[i][2] * gz);
    return [
      [at(0, 0, -depth), at(0, 0, palmZ)],
      [at(-half, 0, tipZ), at(-half, 0, palmZ), at(half, 0, palmZ), at(half, 0, tipZ)],
    ];
  }

  // ------------------------------------------------------------------ cloud files
  // Each parser returns a Float32Array of x, y, z triples (finite rows only) or throws
  // an Error whose message says what is wrong, like client/io.py.
  const PLY_TYPES = {
    char: ["Int8", 1], int8: ["Int8", 1], uchar: ["Uint8", 1], uint8: ["Uint8", 1],
    short: ["Int16", 2], int16: ["Int16", 2], ushort: ["Uint16", 2], uint16: ["Uint16", 2],
    int: ["Int32", 4], int32: ["Int32", 4], uint: ["Uint32", 4], uint32: ["Uint32", 4],
    float: ["Float32", 4], float32: ["Float32", 4], double: ["Float64", 8],
    float64: ["Float64", 8],
  };

  function findHeaderEnd(bytes, marker) {
    const limit = Math.min(bytes.length, 1 << 20);
    const text = new TextDecoder("latin1").decode(bytes.subarray(0, limit));
    const m = new RegExp("(^|\\n)" + marker + "[^\\n]*\\n").exec(text);
    return m ? { end: m.index + m[0].length, text: text.slice(0, m.index + m[0].length) } : null;
  }

  function parsePly(buffer) {
    const bytes = new Uint8Array(buffer);
    const head = findHeaderEnd(bytes, "end_header");
    if (!head || !head.text.startsWith("ply")) {
      throw new Error(head ? "not a PLY file (it does not start with 'ply')"
                           : "PLY header has no 'end_header' line");
    }
    let format = null;
    const elements = [];
    const lines = head.text.split(/\r?\n/);
    for (let i = 1; i < lines.length; i++) {
      const w = lines[i].trim().split(/\s+/);
      if (!w[0] || w[0] === "comment" || w[0] === "obj_info" || w[0] === "end_header") continue;
      if (w[0] === "format") {
        format = w[1];
      } else if (w[0] === "element") {
        elements.push({ name: w[1], count: parseInt(w[2], 10), props: [] });
      } else if (w[0] === "property" && elements.length) {
        const list = w[1] === "list";
        const type = list ? w[3] : w[1];
        if (!PLY_TYPES[type] || (list && !PLY_TYPES[w[2]])) {
          throw new Error(`PLY header line ${i + 1}: unknown property type in '${lines[i]}'`);
        }
        elements[elements.length - 1].props.push(
          { name: list ? w[4] : w[2], type: PLY_TYPES[type], count: list ? PLY_TYPES[w[2]] : null });
      } else {
        throw new Error(`PLY header line ${i + 1}: unexpected '${lines[i].trim()}'`);
      }
    }
    if (!["ascii", "binary_little_endian", "binary_big_endian"].includes(format)) {
      throw new Error(`PLY format '${format}' is unknown; expected ascii or binary_*_endian`);
    }
    const vertex = elements.find((e) => e.name === "vertex");
    if (!vertex) throw new Error("PLY file has no 'vertex' element");
    const names = vertex.props.map((p) => p.name);
    const cols = ["x", "y", "z"].map((c) => names.indexOf(c));
    if (cols.includes(-1)) {
      throw new Error(`PLY vertex element lacks x, y or z (properties: ${names.join(", ")})`);
    }
    const out = new Float64Array(vertex.count * 3);
    if (format === "ascii") {
      const rows = new TextDecoder("latin1").decode(bytes.subarray(head.end))
        .split(/\r?\n/).filter((r) => r.trim());
      let start = 0;
      for (const e of elements) { if (e === vertex) break; start += e.count; }
      if (rows.length < start + vertex.count) {
        throw new Error(`PLY header declares ${vertex.count} vertices, the file ends early`);
      }
      for (let i = 0; i < vertex.count; i++) {
        const tok = rows[start + i].trim().split(/\s+/);
        if (tok.length < vertex.props.length) {
          throw new Error(`PLY vertex ${i} has ${tok.length} values, the header declares ` +
                          `${vertex.props.length} properties`);
        }
        let k = 0;
        vertex.props.forEach((p, j) => {
          if (p.count) { k += parseInt(tok[k], 10) + 1; return; }
          const c = cols.indexOf(j);
          if (c >= 0) out[3 * i + c] = Number(tok[k]);
          k++;
        });
      }
      return finiteRows(out);
    }
    const little = format === "binary_little_endian";
    const view = new DataView(buffer);
    let off = head.end;
    const read = (t) => {
      if (off + t[1] > view.byteLength) throw new Error("PLY data ends early (truncated?)");
      const v = view["get" + t[0]](off, little);
      off += t[1];
      return v;
    };
    for (const e of elements) {
      for (let i = 0; i < e.count; i++) {
        for (let j = 0; j < e.props.length; j++) {
          const p = e.props[j];
          if (p.count) {
            const n = read(p.count);
            off += n * p.type[1];
          } else if (e === vertex && cols.includes(j)) {
            out[3 * i + cols.indexOf(j)] = read(p.type);
          } else {
            off += p.type[1];
          }
        }
      }
      if (e === vertex) break;
    }
    if (off > view.byteLength) throw new Error("PLY data ends early (truncated?)");
    return finiteRows(out);
  }

  function parseText(buffer) {
    const text = new TextDecoder("utf-8").decode(buffer).replace(/^\uFEFF/, "");
    let cols = [0, 1, 2], first = true;
    const vals = [];
    const lines = text.split(/\r?\n/);
    for (let n = 0; n < lines.length; n++) {
      const line = lines[n].split("#")[0].trim();
      if (!line) continue;
      const tok = line.split(/[\s,;]+/).filter(Boolean);
      if (first) {
        first = false;
        if (!isFinite(Number(tok[0])) && !/^[+-]?(nan|inf(inity)?)$/i.test(tok[0])) {
          const names = tok.map((t) => t.toLowerCase().replace(/^\/+/, ""));
          if (["x", "y", "z"].every((c) => names.includes(c))) {
            cols = ["x", "y", "z"].map((c) => names.indexOf(c));
          }
          continue;
        }
        if (tok.length === 1 && /^\d+$/.test(tok[0])) continue; // a point count (.pts)
      }
      if (tok.length <= Math.max(...cols)) {
        throw new Error(`line ${n + 1} has ${tok.length} values, expected x y z`);
      }
      for (const c of cols) {
        const v = Number(tok[c]);
        if (Number.isNaN(v) && !/nan/i.test(tok[c])) {
          throw new Error(`line ${n + 1} is not numeric: '${lines[n].trim()}'`);
        }
        vals.push(v);
      }
    }
    return finiteRows(Float64Array.from(vals));
  }

  function parseNpy(buffer) {
    const bytes = new Uint8Array(buffer);
    if (bytes[0] !== 0x93 || new TextDecoder("latin1").decode(bytes.subarray(1, 6)) !== "NUMPY") {
      throw new Error("not a .npy file");
    }
    const view = new DataView(buffer);
    const major = bytes[6];
    const hlen = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
    const hstart = major === 1 ? 10 : 12;
    const header = new TextDecoder("latin1").decode(bytes.subarray(hstart, hstart + hlen));
    const descr = /'descr':\s*'([<>|=])([fiu])(\d)'/.exec(header);
    const shape = /'shape':\s*\((\d+),\s*(\d+)\s*\)/.exec(header);
    if (!descr || !shape || /'fortran_order':\s*True/.test(header)) {
      throw new Error("only C-order (M, K >= 3) numeric .npy arrays are read; got " + header.trim());
    }
    const [m, k] = [parseInt(shape[1], 10), parseInt(shape[2], 10)];
    if (k < 3) throw new Error(`array has shape (${m}, ${k}), expected (M, 3) or (M, K >= 3)`);
    const size = parseInt(descr[3], 10);
    const getter = { f: "Float", i: "Int", u: "Uint" }[descr[2]] + size * 8;
    if (!view["get" + getter] || (descr[2] === "f" && size < 4)) {
      throw new Error(`unsupported dtype ${descr[0]}`);
    }
    const little = descr[1] !== ">";
    const out = new Float64Array(m * 3);
    let off = hstart + hlen;
    if (off + m * k * size > buffer.byteLength) throw new Error(".npy data ends early");
    for (let i = 0; i < m; i++) {
      for (let c = 0; c < 3; c++) out[3 * i + c] = Number(view["get" + getter](off + c * size, little));
      off += k * size;
    }
    return finiteRows(out);
  }

  function finiteRows(xyz) {
    const keep = [];
    for (let i = 0; i + 2 < xyz.length; i += 3) {
      if (isFinite(xyz[i]) && isFinite(xyz[i + 1]) && isFinite(xyz[i + 2])) {
        keep.push(xyz[i], xyz[i + 1], xyz[i + 2]);
      }
    }
    const pts = Float32Array.from(keep);
    pts.dropped = xyz.length / 3 - pts.length / 3;
    return pts;
  }

  /** Parse a cloud file by its suffix (else its first bytes). */
  function parseCloud(name, buffer) {
    const suffix = (name.match(/\.[^.]+$/) || [""])[0].toLowerCase();
    const b = new Uint8Array(buffer, 0, Math.min(6, buffer.byteLength));
    const magic = (s) => [...s].every((ch, i) => b[i] === ch.charCodeAt(0));
    if (suffix === ".ply" || magic("ply")) return parsePly(buffer);
    if (suffix === ".npy" || magic("\x93NUMPY")) return parseNpy(buffer);
    if (suffix === ".pcd") {
      throw new Error("PCD is not read in the browser; convert it to PLY, e.g. in Python: " +
                      "client.io.write_ply('cloud.ply', client.io.read_cloud('cloud.pcd'))");
    }
    return parseText(buffer);
  }

  /** base64 of little-endian float32 triples (the contract's points_b64). */
  function encodePoints(pts) {
    const buf = new ArrayBuffer(pts.length * 4);
    const view = new DataView(buf);
    for (let i = 0; i < pts.length; i++) view.setFloat32(4 * i, pts[i], true);
    const bytes = new Uint8Array(buf);
    let s = "";
    for (let i = 0; i < bytes.length; i += 0x8000) {
      s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
    }
    return btoa(s);
  }

  // ------------------------------------------------------------------ service calls
  function headers(json) {
    const h = {};
    if (json) h["Content-Type"] = "application/json";
    const key = $("apikey").value.trim();
    if (key) h["x-api-key"] = key;
    return h;
  }

  async function api(path, options) {
    let r;
    try {
      r = await fetch(path, options);
    } catch (e) {
      throw new Error(`cannot reach the service (${path}): ${e.message}`);
    }
    let body = null;
    try { body = await r.json(); } catch (e) { body = null; }
    if (!r.ok) {
      const detail = body && body.detail ? body.detail : r.statusText;
      throw new Error(`HTTP ${r.status} from ${path}: ${detail}`);
    }
    return body;
  }

  function showError(msg) {
    const box = $("error");
    box.textContent = msg;
    box.hidden = !msg;
  }

  function setState(s) { document.body.dataset.state = s; }

  // ------------------------------------------------------------------ drawing
  const fmt = (v, d) => (v === null || v === undefined ? "" : Number(v).toFixed(d));

  function cloudTrace(points, values, title) {
    const xs = [], ys = [], zs = [];
    const flat = points instanceof Float32Array;
    const n = flat ? points.length / 3 : points.length;
    for (let i = 0; i < n; i++) {
      const p = flat ? [points[3 * i], points[3 * i + 1], points[3 * i + 2]] : points[i];
      xs.push(p[0]); ys.push(p[1]); zs.push(p[2]);
    }
    const marker = { size: 2.6, opacity: 0.9 };
    if (values) {
      Object.assign(marker, {
        color: values, colorscale: "Viridis", cmin: 0, cmax: 1, showscale: true,
        colorbar: { title: { text: title, side: "right" }, thickness: 14, len: 0.7, x: 1.0 },
      });
    } else {
      marker.color = "#8a94a6";
    }
    return {
      type: "scatter3d", mode: "markers", name: values ? "cloud" : "cloud (not planned yet)",
      x: xs, y: ys, z: zs, marker,
      hovertemplate: values ? `${title}: %{marker.color:.2f}<extra></extra>` : "<extra></extra>",
    };
  }

  function gripperTrace(grasps, indices, colour, width, name) {
    const xs = [], ys = [], zs = [], text = [];
    const dims = outlineDims(state.response && state.response.gripper);
    for (const i of indices) {
      const g = grasps[i];
      const label = `#${i + 1} score ${fmt(g.score, 3)} · width ${fmt(g.width * 1000, 1)} mm`;
      for (const line of gripperLines(g.pose, g.width, dims)) {
        for (const p of line) { xs.push(p[0]); ys.push(p[1]); zs.push(p[2]); text.push(label); }
        xs.push(null); ys.push(null); zs.push(null); text.push(null);
      }
    }
    return { type: "scatter3d", mode: "lines", name, x: xs, y: ys, z: zs, text,
             line: { color: colour, width }, hovertemplate: "%{text}<extra></extra>" };
  }

  function draw() {
    if (typeof Plotly === "undefined") return;
    const resp = state.response;
    const traces = [];
    if (resp && resp.affordance) {
      const key = $("colour").value;
      const values = key === "task" ? resp.affordance.task : resp.affordance.regions[key];
      const title = key === "task" ? `A(${resp.task})` : `P(${key})`;
      traces.push(cloudTrace(resp.affordance.points, values, title));
    } else if (state.cloud) {
      traces.push(cloudTrace(state.cloud, null, ""));
    }
    if (resp && resp.grasps.length) {
      const shown = Math.max(1, parseInt($("shown").value, 10) || 1);
      const others = [];
      for (let i = 0; i < Math.min(shown, resp.grasps.length); i++) {
        if (i !== state.selected) others.push(i);
      }
      if (others.length) traces.push(gripperTrace(resp.grasps, others, "#f28e2b", 3, "grasps"));
      const sel = state.selected;
      traces.push(gripperTrace(resp.grasps, [sel], "#d62728", 7,
                               sel === 0 ? "top grasp" : `grasp #${sel + 1}`));
    }
    const axis = (t) => ({ title: { text: t }, backgroundcolor: "#fafbfc", gridcolor: "#e3e6ea",
                           zerolinecolor: "#c9ced6", showspikes: false });
    const layout = {
      margin: { l: 0, r: 0, t: 0, b: 0 },
      paper_bgcolor: "#ffffff",
      showlegend: true,
      legend: { x: 0.01, y: 0.99, bgcolor: "rgba(255,255,255,0.8)" },
      uirevision: state.cloudName,
      scene: { aspectmode: "data", xaxis: axis("x (m)"), yaxis: axis("y (m)"),
               zaxis: axis("z (m)"), camera: { eye: { x: 1.3, y: 1.3, z: 0.9 } } },
    };
    Plotly.react("plot", traces, layout, { displaylogo: false, responsive: true });
  }

  function flag(on, yes, no) {
    return `<span class="flag${on ? "" : " bad"}">${on ? yes : no}</span>`;
  }

  function renderTable() {
    const body = $("grasps").querySelector("tbody");
    body.innerHTML = "";
    const resp = state.response;
    if (!resp) return;
    if (!resp.grasps.length) {
      const tr = document.createElement("tr");
      tr.className = "empty";
      tr.innerHTML = `<td colspan="8">No grasps came back${resp.reason ? ": " +
        escapeHtml(resp.reason) : "."}</td>`;
      body.appendChild(tr);
      return;
    }
    resp.grasps.forEach((g, i) => {
      const tr = document.createElement("tr");
      tr.dataset.rank = String(i + 1);
      if (i === state.selected) tr.className = "selected";
      const p = g.pose;
      tr.innerHTML = `<td>${i + 1}</td>` +
        `<td>${fmt(p[0], 3)}, ${fmt(p[1], 3)}, ${fmt(p[2], 3)}</td>` +
        `<td>${fmt(p[3], 3)}, ${fmt(p[4], 3)}, ${fmt(p[5], 3)}, ${fmt(p[6], 3)}</td>` +
        `<td>${fmt(g.width * 1000, 1)}</td><td>${fmt(g.stability, 3)}</td>` +
        `<td>${fmt(g.affordance, 3)}</td><td>${fmt(g.score, 3)}</td><td>` +
        flag(g.collision_free, "collision-free", "collides") +
        flag(g.inside, "inside", "outside") +
        (g.refined ? '<span class="flag info">refined</span>' : "") + "</td>";
      tr.addEventListener("click", () => { state.selected = i; renderTable(); draw(); });
      body.appendChild(tr);
    });
  }

  function renderSummary(roundTripMs) {
    const r = state.response;
    const t = r.timing_ms;
    const parts = [
      `<b>${r.grasps.length}</b> grasp${r.grasps.length === 1 ? "" : "s"} for task <b>${escapeHtml(r.task)}</b>`,
      `model ${escapeHtml(r.model.name)} ${escapeHtml(r.model.version)} (${escapeHtml(r.model.sha256.slice(0, 12))})`,
      `timing: preprocess ${fmt(t.preprocess, 1)} ms, inference ${fmt(t.inference, 1)} ms, ` +
        `refine ${fmt(t.refine, 1)} ms, total ${fmt(t.total, 1)} ms ` +
        `(round trip ${fmt(roundTripMs, 0)} ms)`,
    ];
    if (r.reason) parts.push(`note: ${escapeHtml(r.reason)}`);
    $("summary").innerHTML = parts.join(" · ");
  }

  function escapeHtml(s) {
    return String(s).replace(/[&<>"']/g, (c) => (
      { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
  }

  // ------------------------------------------------------------------ actions
  function setCloud(points, name, info) {
    state.cloud = points;
    state.cloudName = name;
    state.response = null;
    state.selected = 0;
    renderTable();
    $("cloud-info").textContent = info;
    $("summary").textContent = "Cloud loaded; press “Plan grasps”.";
    updateRunButton();
    draw();
  }

  async function loadExample(name) {
    if (!name) return;
    showError("");
    const data = await api(`viewer/examples/${encodeURIComponent(name)}`, {});
    const flat = new Float32Array(data.points.length * 3);
    data.points.forEach((p, i) => flat.set(p, 3 * i));
    $("file").value = "";
    setCloud(flat, name, `${name}: ${data.count} points (bundled example)`);
  }

  async function loadFile(file) {
    showError("");
    const buffer = await file.arrayBuffer();
    let pts;
    try {
      pts = parseCloud(file.name, buffer);
    } catch (e) {
      throw new Error(`${file.name}: ${e.message}`);
    }
    if (pts.length / 3 < MIN_POINTS) {
      throw new Error(`${file.name}: ${pts.length / 3} points, at least ${MIN_POINTS} are needed`);
    }
    $("example").value = "";
    const dropped = pts.dropped ? `, ${pts.dropped} non-finite rows dropped` : "";
    setCloud(pts, file.name, `${file.name}: ${pts.length / 3} points${dropped}`);
  }

  async function loadServiceInfo() {
    const [tasks, models, grippers] = await Promise.all([
      api("v1/tasks", { headers: headers(false) }),
      api("v1/models", { headers: headers(false) }),
      api("v1/grippers", { headers: headers(false) }),
    ]);
    state.grippers = grippers.grippers || {};
    const gsel = $("gripper");
    const gkeep = gsel.value;
    gsel.innerHTML = "";
    for (const name of Object.keys(state.grippers)) {
      const d = state.grippers[name];
      gsel.add(new Option(`${name} (${(d.max_opening * 1000).toFixed(0)} mm)`, name));
    }
    gsel.value = gkeep && state.grippers[gkeep] ? gkeep : (grippers.default || "panda");
    state.tasks = tasks.tasks;
    const sel = $("task");
    const keep = sel.value;
    sel.innerHTML = "";
    for (const name of Object.keys(state.tasks)) sel.add(new Option(name, name));
    if (keep && state.tasks[keep]) sel.value = keep;
    const msel = $("model");
    const mkeep = msel.value;
    msel.innerHTML = "";
    msel.add(new Option(`(default: ${models.default})`, ""));
    for (const name of Object.keys(models.models)) msel.add(new Option(name, name));
    if (mkeep && models.models[mkeep]) msel.value = mkeep;
    const d = models.models[models.default] || {};
    const hosted = Object.keys(models.models).length;
    $("service").textContent = `model ${models.default}: ${d.name || ""} ${d.version || ""}` +
      `${d.device ? " on " + d.device : ""} · ${hosted} hosted model${hosted === 1 ? "" : "s"}`;
    showTaskInfo();
    updateRunButton();
  }

  function showTaskInfo() {
    const t = state.tasks[$("task").value];
    $("task-info").textContent = t ? `target regions: ${t.join(", ")}` : "";
  }

  function updateRunButton() {
    $("run").disabled = state.busy || !state.cloud || !$("task").value;
  }

  async function plan() {
    if (!state.cloud) throw new Error("load a cloud first (an example or a file)");
    const body = {
      points_b64: encodePoints(state.cloud),
      task: $("task").value,
      num_grasps: Math.min(100, Math.max(1, parseInt($("num").value, 10) || 10)),
      refine: $("refine").checked,
      return_affordance: true,
      mode: $("mode").value,
    };
    if ($("model").value) body.model = $("model").value;
    if ($("gripper").value) body.gripper = $("gripper").value;
    showError("");
    state.busy = true;
    updateRunButton();
    setState("planning");
    $("summary").textContent = "Planning…";
    const t0 = performance.now();
    try {
      state.response = await api("v1/grasp", { method: "POST", headers: headers(true),
                                               body: JSON.stringify(body) });
    } finally {
      state.busy = false;
      updateRunButton();
    }
    state.selected = 0;
    const regionSel = $("colour");
    const keep = regionSel.value;
    regionSel.innerHTML = "";
    regionSel.add(new Option(`task affordance A(${state.response.task})`, "task"));
    for (const r of Object.keys((state.response.affordance || {}).regions || {})) {
      regionSel.add(new Option(`region P(${r} | p)`, r));
    }
    regionSel.value = [...regionSel.options].some((o) => o.value === keep) ? keep : "task";
    renderTable();
    renderSummary(performance.now() - t0);
    draw();
    setState("done");
  }

  // Run an action, show its error in the page, and record the outcome for tests.
  async function guarded(fn) {
    try {
      await fn();
    } catch (e) {
      showError(e.message || String(e));
      setState("error");
    }
  }

  function webglAvailable() {
    try {
      const c = document.createElement("canvas");
      return !!(c.getContext("webgl") || c.getContext("experimental-webgl"));
    } catch (e) {
      return false;
    }
  }

  async function init() {
    const q = new URLSearchParams(location.search);
    if (typeof Plotly === "undefined") {
      showError("plotly.min.js did not load (it comes from the Python `plotly` package on the " +
                "service); the 3D view is off, the table still works.");
    } else if (!webglAvailable()) {
      showError("This browser has no WebGL, which the 3D view needs; the table still works.");
    }
    $("controls").addEventListener("submit", (ev) => { ev.preventDefault(); guarded(plan); });
    $("example").addEventListener("change", () => guarded(() => loadExample($("example").value)));
    $("file").addEventListener("change", () => {
      const f = $("file").files[0];
      if (f) guarded(() => loadFile(f));
    });
    $("task").addEventListener("change", () => { showTaskInfo(); updateRunButton(); });
    $("apikey").addEventListener("change", () => guarded(async () => {
      await loadServiceInfo();
      showError("");
      setState("ready");
    }));
    $("colour").addEventListener("change", draw);
    $("shown").addEventListener("change", draw);

    if (q.has("num_grasps")) $("num").value = q.get("num_grasps");
    if (q.has("shown")) $("shown").value = q.get("shown");
    if (q.has("mode")) $("mode").value = q.get("mode");
    if (q.has("refine")) $("refine").checked = !["0", "false", "off"].includes(q.get("refine"));
    draw();

    await guarded(async () => {
      const ex = await api("viewer/examples", {});
      for (const e of ex.examples) $("example").add(new Option(e.name, e.name));
    });
    await guarded(loadServiceInfo);
    if (document.body.dataset.state === "error") return;
    if (q.has("task")) {
      if (!state.tasks[q.get("task")]) {
        showError(`task ${q.get("task")} from the URL is not a task of this service`);
        setState("error");
        return;
      }
      $("task").value = q.get("task");
      showTaskInfo();
    }
    if (q.has("model")) $("model").value = q.get("model");
    if (q.has("gripper")) $("gripper").value = q.get("gripper");
    if (q.has("example")) {
      $("example").value = q.get("example");
      await guarded(() => loadExample(q.get("example")));
      if (document.body.dataset.state === "error") return;
    }
    setState("ready");
    if (q.get("autorun") === "1" && state.cloud) await guarded(plan);
  }

  // For tests and the console.
  window.igsfViewer = { state, gripperLines, quatToMatrix, parseCloud, parsePly, parseText,
                        parseNpy, encodePoints, plan: () => guarded(plan) };
  document.addEventListener("DOMContentLoaded", () => { init(); });
})();
