function render({ model, el }) {
  const W = model.get("width"), H = model.get("height");
  const root = document.createElement("div");
  root.className = "hallnb-rodview";
  const canvas = document.createElement("canvas");
  const dpr = window.devicePixelRatio || 1;
  canvas.width = W * dpr; canvas.height = H * dpr;
  canvas.style.width = W + "px"; canvas.style.height = H + "px";
  canvas.style.cursor = "grab";
  const info = document.createElement("div");
  info.style.font = "12px monospace";
  root.append(canvas, info);
  el.append(root);
  const ctx = canvas.getContext("2d");
  ctx.scale(dpr, dpr);
  const L = model.get("length"), N = model.get("segments"), keep = model.get("history_s");
  const colors = ["#1f77b4", "#d62728", "#2ca02c"], names = ["torsion", "bend y", "bend z"];
  let az = -0.9, el_ = 0.35, drag = null;
  let frame = null, hist = [], dirty = false, drawn = 0, times = [], fps = 0, delay = NaN;
  canvas.addEventListener("mousedown", e => { drag = [e.clientX, e.clientY, az, el_]; });
  window.addEventListener("mouseup", () => { drag = null; });
  window.addEventListener("mousemove", e => {
    if (!drag) return;
    az = drag[2] + (e.clientX - drag[0]) * 0.01;
    el_ = Math.max(-1.5, Math.min(1.5, drag[3] + (e.clientY - drag[1]) * 0.01));
    dirty = true; requestAnimationFrame(draw);
  });
  function project(p) {  // rod frame (x along the rod) -> screen: x down, y/z across
    const ca = Math.cos(az), sa = Math.sin(az), ce = Math.cos(el_), se = Math.sin(el_);
    const u = ca * p[1] - sa * p[2];
    const w = sa * p[1] + ca * p[2];
    const v = ce * p[0] - se * w;
    return [u, v];
  }
  function drawRod(x0, y0, size) {
    ctx.strokeStyle = "#ccc"; ctx.lineWidth = 1;
    ctx.strokeRect(x0, y0, size, size);
    const s = 0.9 * size / (2 * L), cx = x0 + size / 2, cy = y0 + 0.05 * size;
    const axes = [[L, 0, 0], [0, L / 3, 0], [0, 0, L / 3]];
    const labels = ["x", "y", "z"];
    for (let k = 0; k < 3; k++) {
      const q = project(axes[k]);
      ctx.strokeStyle = "#bbb"; ctx.beginPath(); ctx.moveTo(cx, cy);
      ctx.lineTo(cx + s * q[0], cy + s * q[1]); ctx.stroke();
      ctx.fillStyle = "#999"; ctx.fillText(labels[k], cx + s * q[0] + 3, cy + s * q[1]);
    }
    if (!frame) return;
    const pts = frame.backbone, per = (pts.length - 1) / N;
    ctx.lineWidth = 4; ctx.lineCap = "round";
    for (let i = 0; i < pts.length - 1; i++) {
      const a = project(pts[i]), b = project(pts[i + 1]);
      ctx.strokeStyle = ["#444", "#888", "#444"][Math.min(N - 1, Math.floor(i / per)) % 3];
      ctx.beginPath(); ctx.moveTo(cx + s * a[0], cy + s * a[1]);
      ctx.lineTo(cx + s * b[0], cy + s * b[1]); ctx.stroke();
    }
    const t = project(pts[pts.length - 1]);
    ctx.fillStyle = "#d62728"; ctx.beginPath();
    ctx.arc(cx + s * t[0], cy + s * t[1], 4, 0, 2 * Math.PI); ctx.fill();
  }
  function drawStrains(x0, y0, w, h) {
    const lim = model.get("strain_limit"), rowH = h / N;
    const tEnd = hist.length ? hist[hist.length - 1][0] : 0;
    for (let i = 0; i < N; i++) {
      const top = y0 + i * rowH, mid = top + rowH / 2, k = (rowH / 2 - 6) / lim;
      ctx.strokeStyle = "#ddd"; ctx.lineWidth = 1; ctx.strokeRect(x0, top + 2, w, rowH - 4);
      ctx.beginPath(); ctx.moveTo(x0, mid); ctx.lineTo(x0 + w, mid); ctx.stroke();
      ctx.fillStyle = "#555"; ctx.fillText(`segment ${i + 1} (rad/m, +-${lim})`, x0 + 4, top + 14);
      for (let c = 0; c < 3; c++) {
        ctx.strokeStyle = colors[c]; ctx.lineWidth = 1.5; ctx.beginPath();
        let started = false;
        for (const r of hist) {
          const x = x0 + w * (1 - (tEnd - r[0]) / keep);
          const y = mid - k * Math.max(-lim, Math.min(lim, r[1 + 3 * i + c]));
          if (started) ctx.lineTo(x, y); else { ctx.moveTo(x, y); started = true; }
        }
        ctx.stroke();
      }
    }
    for (let c = 0; c < 3; c++) {
      ctx.fillStyle = colors[c]; ctx.fillText(names[c], x0 + w - 150 + 50 * c, y0 + 14);
    }
  }
  let strainsAt = 0;
  function draw() {
    if (!dirty) return;
    dirty = false;
    ctx.font = "11px sans-serif";
    const size = Math.min(H, W * 0.45), t0 = performance.now();
    ctx.clearRect(0, 0, size + 5, H);
    drawRod(0, 0, size);
    if (t0 - strainsAt > 100) {  // the strains scroll slowly: 10 redraws a second suffice
      strainsAt = t0;
      ctx.clearRect(size + 5, 0, W - size - 5, H);
      drawStrains(size + 10, 0, W - size - 10, H);
    }
    root.dataset.drawMs = (performance.now() - t0).toFixed(2);
    if (frame) {
      const now = Date.now();
      drawn += 1; times.push(now);
      while (times.length && now - times[0] > 2000) times.shift();
      fps = times.length > 1 ? 1000 * (times.length - 1) / (now - times[0]) : 0;
      delay = now - frame.t_arrival_ms;
      root.dataset.framesDrawn = drawn; root.dataset.seq = frame.seq;
      root.dataset.tBoard = frame.t_board; root.dataset.delayMs = delay.toFixed(1);
      root.dataset.fps = fps.toFixed(1); root.dataset.sent = frame.sent || 0;
      info.textContent = `frame ${frame.n_frames} (seq ${frame.seq}, ` +
        `board ${frame.t_board.toFixed(2)} s)` +
        ` | drawn ${fps.toFixed(0)}/s | the picture is ${delay.toFixed(0)} ms behind the port` +
        ` | ${frame.dropped} lines dropped`;
    }
  }
  function onFrame() {
    const f = model.get("frame");
    if (!f || !f.backbone) return;
    if (frame && f.start > frame.n_frames) hist = [];
    for (const r of f.rows) hist.push(r);
    const tEnd = hist.length ? hist[hist.length - 1][0] : 0;
    let cut = 0;
    while (cut < hist.length && tEnd - hist[cut][0] > keep) cut++;
    if (cut) hist.splice(0, cut);
    frame = f; dirty = true; received += 1;
    root.dataset.received = received;
    draw();  // at once: waiting for an animation frame would let frames pile up unseen
  }
  let received = 0, ticks = 0;
  function tick() {  // the browser's animation frames: how often it can show a new picture
    ticks += 1; root.dataset.animationFrames = ticks; requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
  model.on("change:frame", onFrame);
  dirty = true; draw(); onFrame();
}
export default { render };
