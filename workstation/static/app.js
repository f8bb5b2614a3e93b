// trusbot workstation front end: plain JS, one WebSocket to the workstation server.
// Text messages are JSON; binary ones are [kind u8][header length u32 BE][JSON header][image].
"use strict";

(function () {
  const role = document.body.dataset.role;
  const $ = (id) => document.getElementById(id);
  const T = {
    ws: null, role, state: null, frames: 0, lastSeq: -1, lastFrameHeader: null,
    calibration: null, volume: null, plan: null, replies: [], errors: [], progress: {},
    nextId: 1, sliceIndex: null,
  };
  window.trusbot = T;

  // ------------------------------------------------------------------ log
  function log(text, kind) {
    const li = document.createElement("li");
    li.className = kind || "info";
    li.textContent = new Date().toLocaleTimeString() + "  " + text;
    const ol = $("log");
    ol.prepend(li);
    while (ol.children.length > 200) ol.lastChild.remove();
  }

  // ------------------------------------------------------------------ socket
  function wsUrl() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const q = new URLSearchParams(location.search);
    const fps = q.get("fps") ? `fps=${encodeURIComponent(q.get("fps"))}` : "";
    if (role === "operator") {
      const token = q.get("token") || "";
      return `${proto}//${location.host}/ws?token=${encodeURIComponent(token)}${fps ? "&" + fps : ""}`;
    }
    return `${proto}//${location.host}/ws/observer${fps ? "?" + fps : ""}`;
  }

  let backoff = 500;
  function connect() {
    const ws = new WebSocket(wsUrl());
    ws.binaryType = "arraybuffer";
    T.ws = ws;
    ws.onopen = () => { backoff = 500; $("link").textContent = "online"; $("link").className = "badge ok"; };
    ws.onclose = (ev) => {
      $("link").textContent = "offline"; $("link").className = "badge bad";
      if (ev.code === 4403) { log("the server refused the operator link (token)", "error"); return; }
      setTimeout(connect, backoff); backoff = Math.min(backoff * 2, 5000);
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") onJson(JSON.parse(ev.data));
      else onBinary(ev.data);
    };
  }

  function send(obj) {
    if (T.ws && T.ws.readyState === WebSocket.OPEN) { T.ws.send(JSON.stringify(obj)); return true; }
    log("not connected: " + (obj.name || obj.t) + " not sent", "error");
    return false;
  }

  function cmd(name, args) {
    const id = T.nextId++;
    send({ t: "cmd", id, name, args: args || {} });
    return id;
  }
  T.cmd = cmd;

  // ------------------------------------------------------------------ binary
  function onBinary(buf) {
    const dv = new DataView(buf);
    const kind = dv.getUint8(0);
    const n = dv.getUint32(1);
    const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 5, n)));
    const body = new Uint8Array(buf, 5 + n);
    if (kind === 1) drawFrame(header, body);
    else if (kind === 2) drawSlice(header, body);
  }

  let fpsCount = 0, fpsT0 = performance.now(), fps = 0;
  function drawFrame(h, body) {
    createImageBitmap(new Blob([body], { type: "image/jpeg" })).then((bmp) => {
      const c = $("live");
      if (c.width !== h.w || c.height !== h.h) {
        c.width = h.w; c.height = h.h; $("overlay").width = h.w; $("overlay").height = h.h;
      }
      c.getContext("2d").drawImage(bmp, 0, 0);
      bmp.close();
      T.frames++; T.lastSeq = h.seq; T.lastFrameHeader = h;
      fpsCount++;
      const now = performance.now();
      if (now - fpsT0 > 1000) { fps = fpsCount * 1000 / (now - fpsT0); fpsCount = 0; fpsT0 = now; }
      $("frame-info").textContent = `frame ${h.seq} · ${fps.toFixed(1)} fps · depth ${h.depth_mm ?? "?"} mm` +
        (h.moving ? " · robot moving" : "");
      $("frame-info").dataset.seq = h.seq;
      drawGuide(h.depth_mm);
      // one credit back per frame drawn, on the next paint: the server never sends more than
      // this screen shows
      requestAnimationFrame(() => send({ t: "ack", seq: h.seq }));
    }).catch(() => send({ t: "ack", seq: h.seq }));
  }

  // ------------------------------------------------------------------ guide overlay
  function drawGuide(depth) {
    const c = $("overlay"), g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    const cal = T.calibration;
    if (!cal || !cal.guide || !cal.guide.length) { $("guide-status").textContent = "(needle guide not calibrated)"; return; }
    const ov = cal.guide.find((o) => Math.abs(o.depth_mm - depth) < 1e-6);
    if (!ov) { $("guide-status").textContent = `(probe calibration has no scales at ${depth} mm)`; return; }
    $("guide-status").textContent = `(needle ${ov.needle_length_mm} mm)`;
    g.lineWidth = 2;
    g.strokeStyle = "#33e0ff";
    g.fillStyle = "#33e0ff";
    g.font = "12px sans-serif";
    const pts = ov.points;
    for (let i = 1; i < pts.length; i++) {
      const a = pts[i - 1], b = pts[i];
      g.setLineDash(Math.abs(b[3]) > 2 ? [4, 4] : []);
      g.beginPath(); g.moveTo(a[0], a[1]); g.lineTo(b[0], b[1]); g.stroke();
    }
    g.setLineDash([]);
    for (const p of pts) {
      const mark = ov.needle_length_mm + p[2];
      if (Math.abs(mark / 10 - Math.round(mark / 10)) < 1e-6 && p[0] >= 0 && p[0] < c.width && p[1] >= 0 && p[1] < c.height) {
        g.beginPath(); g.arc(p[0], p[1], 3, 0, 2 * Math.PI); g.fill();
        if (Math.round(mark) % 20 === 0) g.fillText(`${Math.round(mark)}`, p[0] + 6, p[1] - 4);
      }
    }
  }

  // ------------------------------------------------------------------ slices
  function drawSlice(h, body) {
    createImageBitmap(new Blob([body], { type: "image/png" })).then((bmp) => {
      const c = $("slice-" + h.axis);
      c.width = h.w; c.height = h.h;
      c.dataset.index = JSON.stringify(h.index);
      const g = c.getContext("2d");
      g.drawImage(bmp, 0, 0);
      bmp.close();
      const px = slicePixel(h.axis, h.index);
      g.strokeStyle = "rgba(255,220,0,0.6)"; g.lineWidth = 1;
      g.beginPath(); g.moveTo(px[0] + 0.5, 0); g.lineTo(px[0] + 0.5, h.h); g.moveTo(0, px[1] + 0.5); g.lineTo(h.w, px[1] + 0.5); g.stroke();
      if (T.plan && T.plan.volume === h.volume) {
        const t = slicePixel(h.axis, T.plan.voxel);
        g.strokeStyle = "#ff3b3b"; g.lineWidth = 2;
        g.beginPath(); g.arc(t[0], t[1], 4, 0, 2 * Math.PI); g.stroke();
      }
      c.dataset.ready = "1";
    });
  }

  function slicePixel(axis, ijk) {
    const nk = T.volume ? T.volume.shape[2] : 1;
    if (axis === "k") return [ijk[0], ijk[1]];
    if (axis === "j") return [ijk[0], nk - 1 - ijk[2]];
    return [ijk[1], nk - 1 - ijk[2]];
  }

  for (const c of document.querySelectorAll("canvas.slice")) {
    c.addEventListener("click", (ev) => {
      if (!T.volume) return;
      const r = c.getBoundingClientRect();
      const u = (ev.clientX - r.left) * c.width / r.width;
      const v = (ev.clientY - r.top) * c.height / r.height;
      if (role === "operator") {
        log(`planning a target at slice ${c.dataset.axis} (${u.toFixed(0)}, ${v.toFixed(0)})…`);
        cmd("target_plan", { axis: c.dataset.axis, u, v });
      } else {
        // observers navigate the slices only
        const idx = JSON.parse(c.dataset.index || "[0,0,0]");
        const nk = T.volume.shape[2];
        const a = c.dataset.axis, cu = Math.round(u), cv = Math.round(v);
        const next = a === "k" ? [cu, cv, idx[2]] : a === "j" ? [cu, idx[1], nk - 1 - cv] : [idx[0], cu, nk - 1 - cv];
        send({ t: "slice", index: next });
      }
    });
  }

  // ------------------------------------------------------------------ JSON messages
  function onJson(m) {
    switch (m.t) {
      case "hello":
        $("system").textContent = m.system;
        log(`connected as ${m.role} (${m.client_id})`);
        break;
      case "state": showState(m.state); break;
      case "event": {
        const e = m.event;
        if (["fault", "rejection", "emcy"].includes(e.kind)) log(`robot ${e.kind}: ${e.message}`, "error");
        else if (e.kind === "state") log(`robot ${e.message}`);
        break;
      }
      case "progress": showProgress(m.progress); break;
      case "job_end": {
        const j = m.job;
        showProgress(j);
        if (j.error) log(`${j.kind} ${j.state}: ${j.error.message}`, "error");
        else log(`${j.kind} ${j.state}${j.result && j.result.calibration_id ? ": " + j.result.calibration_id : ""}` +
          (j.result && j.result.residual_rms_mm != null ? ` (residual RMS ${j.result.residual_rms_mm.toFixed(3)} mm)` : "") +
          (j.result && j.result.moved ? " — robot moved to the target" : ""), j.state === "done" ? "ok" : "error");
        break;
      }
      case "calibration": T.calibration = m; showCalibration(m); break;
      case "volume":
        T.volume = m; T.sliceIndex = m.index;
        $("volume-info").textContent = `${m.name} · ${m.shape.join("×")} voxels of ${m.spacing_mm[0]} mm · cursor ${m.index.join(",")} = (${m.point_R_mm.map((x) => x.toFixed(1)).join(", ")}) mm in R`;
        break;
      case "reply":
        T.replies.push(m);
        log(m.message, "ok");
        if (m.plan) showPlan(m.plan);
        break;
      case "error":
        T.errors.push(m);
        log(`${m.command ? m.command + ": " : ""}${m.message} [${m.code}]`, "error");
        break;
      case "info": log(m.message); break;
    }
  }

  function fmt(v, unit, d) {
    d = d ?? 2;
    return unit === "rad" ? (v * 180 / Math.PI).toFixed(d) + "°" : v.toFixed(d) + " mm";
  }

  function showState(st) {
    T.state = st;
    const mode = $("mode");
    mode.textContent = st.mode + (st.homed ? "" : " (not homed)");
    mode.className = "badge mode " + st.mode;
    mode.dataset.mode = st.mode;
    $("commander").textContent = st.commander ? `commander: ${st.commander}` : "";
    const tb = document.querySelector("#joints tbody");
    tb.textContent = "";
    for (const j of st.joints) {
      const d = j.drive;
      const tr = document.createElement("tr");
      const cells = [j.name, fmt(j.position, j.unit), fmt(j.setpoint, j.unit),
        `${fmt(j.lower_limit, j.unit, 0)} … ${fmt(j.upper_limit, j.unit, 0)}`, j.homed ? "yes" : "no",
        d.cia402_state.replaceAll("_", " ") + (d.emcy_code ? ` EMCY 0x${d.emcy_code.toString(16)}` : ""),
        d.online ? `${Math.round((d.heartbeat_age_s || 0) * 1000)} ms` : "LOST"];
      for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.append(td); }
      if (!d.online || d.cia402_state.includes("fault")) tr.className = "bad";
      tb.append(tr);
    }
    const on = st.interlocks.needle_inserted;
    $("interlock-state").textContent = on ? "YES — motion that moves the guide is refused" : "no";
    const box = $("interlock");
    if (box && document.activeElement !== box) box.checked = on;
    const f = $("faults");
    f.textContent = "";
    for (const x of st.faults) {
      const p = document.createElement("p"); p.className = "fault"; p.textContent = `fault ${x.source}: ${x.message}`; f.append(p);
    }
    const mp = $("motion-progress");
    if (st.motion) {
      mp.value = st.motion.fraction;
      $("motion-text").textContent = `${st.motion.kind} ${st.motion.move_id}: ${(st.motion.fraction * 100).toFixed(0)} %`;
    } else {
      $("motion-text").textContent = st.last_motion ? `last ${st.last_motion.kind || "motion"}: ${st.last_motion.result}` : "";
      mp.value = st.last_motion && st.last_motion.result === "done" ? 1 : 0;
    }
  }

  function showProgress(p) {
    T.progress[p.job_id] = p;
    const bar = $("job-progress");
    bar.value = p.fraction;
    bar.dataset.job = p.job_id;
    bar.dataset.state = p.state;
    $("job-text").textContent = `${p.kind} ${p.state}: ${(p.fraction * 100).toFixed(0)} % ${p.stage}${p.message ? " — " + p.message : ""}`;
  }

  function num(x, d) { return x == null || Number.isNaN(x) ? "–" : Number(x).toFixed(d); }

  function showCalibration(m) {
    const p = m.probe, n = m.needle;
    const cp = $("cal-probe"), cn = $("cal-needle");
    if (!p) cp.textContent = "probe: not calibrated";
    else {
      const s = p.std_devs || {};
      cp.innerHTML = "";
      const h = document.createElement("p");
      h.innerHTML = `<b>probe</b> <code></code> residual RMS ${num(p.residual_rms_mm, 3)} mm${p.observable === false ? " <b class='bad'>NOT observable</b>" : ""}`;
      h.querySelector("code").textContent = p.id;
      cp.append(h);
      const t = document.createElement("table");
      const rows = [
        ["rotation σ", ["x", "y", "z"].map((a) => num(s[`rot_${a}_I_deg`], 3) + "°").join("  ")],
        ["offset", p.offset_mm.map((x) => num(x, 2)).join(", ") + " mm"],
        ["offset σ", ["x", "y", "z"].map((a) => num(s[`x_P_${a}`], 3)).join(", ") + " mm"],
        ["isocenter O", `(${num(p.isocenter_px[0], 1)}, ${num(p.isocenter_px[1], 1)}) px ± (${num(s.O_u, 2)}, ${num(s.O_v, 2)})`],
        ...Object.entries(p.scales_mm_per_px).map(([d, v]) => [`scales at ${d} mm`, `${num(v[0], 5)}, ${num(v[1], 5)} mm/px`]),
      ];
      for (const [k, v] of rows) { const tr = t.insertRow(); tr.insertCell().textContent = k; tr.insertCell().textContent = v; }
      cp.append(t);
    }
    if (!n) cn.textContent = "needle guide: not calibrated";
    else {
      cn.innerHTML = "";
      const h = document.createElement("p");
      h.innerHTML = "<b>needle guide</b> <code></code>";
      h.querySelector("code").textContent = n.id;
      cn.append(h);
      const t = document.createElement("table");
      const rows = [
        ["direction g_P", n.g_P.map((x) => num(x, 4)).join(", ") + ` (σ ${num(n.g_angle_std_deg, 3)}°)`],
        ["point q_P", n.q_P_mm.map((x) => num(x, 2)).join(", ") + " mm"],
        ["q_P σ", n.q_std_mm.map((x) => num(x, 3)).join(", ") + " mm"],
        ["residual RMS", num(n.residual_rms_mm, 3) + " mm"],
        ["stylet length", num(n.stylet_length_mm, 2) + " mm"],
      ];
      for (const [k, v] of rows) { const tr = t.insertRow(); tr.insertCell().textContent = k; tr.insertCell().textContent = v; }
      cn.append(t);
    }
  }

  function showPlan(plan) {
    T.plan = plan;
    const box = $("plan");
    if (!box) return;
    const q = plan.q_deg_mm || [0, 0, 0, 0];
    $("plan-text").textContent =
      `Target (${plan.target_R_mm.map((x) => x.toFixed(1)).join(", ")}) mm in R, voxel ${plan.voxel.join(",")}. ` +
      `Insert the ${plan.needle_length_mm.toFixed(0)} mm needle to the ${plan.insertion_depth_mm.toFixed(1)} mm mark. ` +
      `Robot goes to ry ${q[0].toFixed(2)}°, rx ${q[1].toFixed(2)}°, rz ${q[2].toFixed(2)}°, d ${q[3].toFixed(2)} mm. Move?`;
    box.hidden = false;
  }

  // ------------------------------------------------------------------ controls (operator)
  if (role === "operator") {
    const val = (id) => parseFloat($(id).value);
    const argsFor = {
      calibrate_probe: () => ({ n_poses: parseInt($("n-poses").value, 10) }),
      calibrate_needle: () => ({ sweep_deg: val("needle-sweep"), step_deg: val("needle-step") }),
      scan: () => ({ kind: "rotary", start: val("scan-from"), stop: val("scan-to"), step: val("scan-step"), spacing_mm: val("scan-spacing") }),
    };
    for (const b of document.querySelectorAll("button[data-cmd]")) {
      b.addEventListener("click", () => {
        const name = b.dataset.cmd;
        cmd(name, argsFor[name] ? argsFor[name]() : {});
      });
    }
    const stop = () => { cmd("stop"); log("STOP sent", "error"); };
    $("stop").addEventListener("click", stop);
    document.addEventListener("keydown", (ev) => { if (ev.key === "Escape") stop(); });
    $("interlock").addEventListener("change", (ev) => cmd("interlock", { needle_inserted: ev.target.checked }));
    $("confirm-move").addEventListener("click", () => {
      if (!T.plan) return;
      cmd("target_go", { plan_id: T.plan.plan_id, speed_scale: val("speed") });
      $("plan").hidden = true;
    });
    $("discard-plan").addEventListener("click", () => {
      if (T.plan) cmd("target_discard", { plan_id: T.plan.plan_id });
      T.plan = null; $("plan").hidden = true;
    });
  }

  connect();
})();
