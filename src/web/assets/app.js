// quadapt web view: live (server-sent events from /api/stream) or replay
// (/api/replay). Read-only: the page never sends anything but GETs.
"use strict";
(function () {
  const XI_NAMES = ["xi1", "xi2", "xi3", "xi4", "xi5", "xi6", "xi7", "xi8"];
  const d = {
    t: [], x: [], y: [], z: [], xd: [], yd: [], zd: [], e: [],
    // The simulator's ground truth beside the estimate, when it sends one.
    xt: [], yt: [], eTrue: [], hasTruth: false,
    xi: XI_NAMES.map(() => []),
    xiTrue: null,
  };
  const st = { info: null, next: 0, nextEvent: 0, phase: "", closed: false, updates: 0, redraws: 0, pending: false };
  // What a test (or a curious user) can read without parsing the DOM.
  window.quadapt = { mode: "", phase: "", samples: 0, updates: 0, redraws: 0, t: null, e: null, xi: null, closed: false };

  const $ = (id) => document.getElementById(id);
  const fmt = (v, n) => (v === null || v === undefined || !isFinite(v) ? "–" : v.toFixed(n));

  // ------------------------------------------------------------ charts
  const charts = { alt: null, err: null, xi: [] };

  function width(el) {
    return Math.max(200, Math.floor(el.clientWidth || 400));
  }

  function makeAlt() {
    const el = $("alt");
    charts.alt = new uPlot({
      width: width(el), height: 180,
      scales: { x: { time: false } },
      axes: [{ label: "t (s)" }, { label: "z (m)" }],
      series: [{ label: "t" }, { label: "z", stroke: "#1f5fbf", width: 1.5 }, { label: "z_d", stroke: "#9aa0aa", dash: [6, 4] }],
      legend: { show: false },
    }, [[], [], []], el);
  }

  function errData() {
    const log = $("elog").checked;
    // A log scale has no place for zero: such a point is a gap.
    const pos = (a) => (log ? a.map((v) => (v !== null && v > 0 ? v : null)) : a);
    return [d.t, pos(d.e), pos(d.eTrue)];
  }

  function makeErr() {
    const el = $("err");
    if (charts.err) charts.err.destroy();
    const log = $("elog").checked;
    charts.err = new uPlot({
      width: width(el), height: 180,
      scales: { x: { time: false }, y: log ? { distr: 3, log: 10 } : { range: (u, lo, hi) => [0, Math.max(hi, 1e-3)] } },
      axes: [{ label: "t (s)" }, { label: "|e| (m)" }],
      series: [{ label: "t" }, { label: "|e|", stroke: "#c0392b", width: 1.5 }, { label: "|e| truth", stroke: "#2d7d46", dash: [6, 4], width: 1.5 }],
      legend: { show: false },
    }, errData(), el);
  }

  function refXi() {
    return d.xiTrue || (st.info && (st.info.xi_true || st.info.xi_identified)) || null;
  }

  function refLabel() {
    if (d.xiTrue || (st.info && st.info.xi_true)) return "xi true";
    if (st.info && st.info.xi_identified) return "xi identified";
    return "reference";
  }

  function xiWidth() {
    return Math.max(160, Math.floor(($("xi").clientWidth || 800) / 4) - 8);
  }

  function makeXi() {
    const grid = $("xi");
    grid.innerHTML = "";
    charts.xi = XI_NAMES.map((name, j) => {
      const cell = document.createElement("div");
      grid.appendChild(cell);
      return new uPlot({
        width: xiWidth(), height: 130,
        title: name,
        scales: { x: { time: false } },
        axes: [{ size: 30 }, { size: 46 }],
        legend: { show: false },
        series: [{}, { label: name + "_hat", stroke: "#1f5fbf", width: 1.5 }, { label: refLabel(), stroke: "#2d7d46", dash: [6, 4], width: 1.5 }],
      }, [[], [], []], cell);
    });
    const body = document.querySelector("#xi-table tbody");
    body.innerHTML = "";
    XI_NAMES.forEach((name) => {
      const tr = document.createElement("tr");
      tr.innerHTML = "<th>" + name + "</th><td></td><td></td>";
      body.appendChild(tr);
    });
  }

  function drawXY() {
    const c = $("xy");
    const ctx = c.getContext("2d");
    const W = c.width, H = c.height, pad = 36;
    ctx.clearRect(0, 0, W, H);
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    const grow = (xs, ys) => {
      for (let i = 0; i < xs.length; i++) {
        const x = xs[i], y = ys[i];
        if (x === null || y === null || !isFinite(x) || !isFinite(y)) continue;
        x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y);
      }
    };
    grow(d.x, d.y); grow(d.xd, d.yd); grow(d.xt, d.yt);
    if (!isFinite(x0)) { x0 = -1; x1 = 1; y0 = -1; y1 = 1; }
    // Equal aspect: one metre is as long on both axes.
    const span = Math.max(x1 - x0, y1 - y0, 0.5) * 1.1;
    const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    const s = Math.min(W - 2 * pad, H - 2 * pad) / span;
    const px = (x) => W / 2 + (x - cx) * s;
    const py = (y) => H / 2 - (y - cy) * s;
    ctx.strokeStyle = "#dde"; ctx.lineWidth = 1; ctx.fillStyle = "#667"; ctx.font = "11px sans-serif";
    const step = Math.pow(10, Math.floor(Math.log10(span / 4)));
    const tick = span / step > 8 ? step * 2 : step;
    for (let g = Math.ceil((cx - span / 2) / tick) * tick; g <= cx + span / 2; g += tick) {
      ctx.beginPath(); ctx.moveTo(px(g), pad / 2); ctx.lineTo(px(g), H - pad / 2); ctx.stroke();
      ctx.fillText(g.toFixed(1), px(g) + 2, H - 4);
    }
    for (let g = Math.ceil((cy - span / 2) / tick) * tick; g <= cy + span / 2; g += tick) {
      ctx.beginPath(); ctx.moveTo(pad / 2, py(g)); ctx.lineTo(W - pad / 2, py(g)); ctx.stroke();
      ctx.fillText(g.toFixed(1), 2, py(g) - 2);
    }
    ctx.fillText("x (m) →", W - 60, H - 16);
    ctx.fillText("y (m) ↑", 4, 12);
    const path = (xs, ys, colour, dash) => {
      ctx.strokeStyle = colour; ctx.lineWidth = 1.6; ctx.setLineDash(dash);
      ctx.beginPath();
      let pen = false;
      for (let i = 0; i < xs.length; i++) {
        const x = xs[i], y = ys[i];
        if (x === null || y === null || !isFinite(x) || !isFinite(y)) { pen = false; continue; }
        if (pen) ctx.lineTo(px(x), py(y)); else ctx.moveTo(px(x), py(y));
        pen = true;
      }
      ctx.stroke();
      ctx.setLineDash([]);
    };
    path(d.xd, d.yd, "#9aa0aa", [6, 4]);
    path(d.x, d.y, "#1f5fbf", []);
    if (d.hasTruth) path(d.xt, d.yt, "#2d7d46", [3, 3]);
    const n = d.x.length;
    if (n > 0 && isFinite(d.x[n - 1]) && isFinite(d.y[n - 1])) {
      ctx.fillStyle = "#1f5fbf";
      ctx.beginPath(); ctx.arc(px(d.x[n - 1]), py(d.y[n - 1]), 4, 0, 2 * Math.PI); ctx.fill();
    }
  }

  function redraw() {
    st.pending = false;
    st.redraws += 1;
    charts.alt.setData([d.t, d.z, d.zd]);
    charts.err.setData(errData());
    const ref = refXi();
    charts.xi.forEach((u, j) => {
      const r = ref ? d.t.map(() => ref[j]) : d.t.map(() => null);
      u.setData([d.t, d.xi[j], r]);
    });
    drawXY();
    const n = d.t.length;
    const last = n ? n - 1 : -1;
    $("r-t").textContent = last >= 0 ? fmt(d.t[last], 1) : "–";
    $("r-e").textContent = last >= 0 ? fmt(d.e[last], 3) + (d.hasTruth ? " (truth " + fmt(d.eTrue[last], 3) + ")" : "") : "–";
    $("r-n").textContent = String(n);
    const rows = document.querySelectorAll("#xi-table tbody tr");
    rows.forEach((tr, j) => {
      tr.children[1].textContent = last >= 0 ? fmt(d.xi[j][last], 4) : "–";
      tr.children[2].textContent = ref ? fmt(ref[j], 4) : "–";
    });
    $("xi-ref-h").textContent = refLabel();
    const q = window.quadapt;
    q.samples = n; q.updates = st.updates; q.redraws = st.redraws; q.phase = st.phase; q.closed = st.closed;
    q.t = last >= 0 ? d.t[last] : null;
    q.e = last >= 0 ? d.e[last] : null;
    q.eTrue = last >= 0 && d.hasTruth ? d.eTrue[last] : null;
    q.xi = last >= 0 ? d.xi.map((s) => s[last]) : null;
  }

  function schedule() {
    if (!st.pending) {
      st.pending = true;
      // At most the feed's 10 Hz; a timer, not an animation frame, so a
      // page in the background keeps its data current too.
      setTimeout(redraw, 100);
    }
  }

  // ------------------------------------------------------------ data
  function val(v) {
    return v === null || v === undefined ? null : v;
  }

  function apply(delta) {
    st.updates += 1;
    st.phase = delta.phase;
    st.closed = !!delta.closed;
    const phase = $("phase");
    phase.textContent = delta.phase;
    phase.classList.toggle("ended", st.closed);
    // Only what is new (a reconnect sends the history again).
    const skip = Math.max(0, st.next - delta.from);
    for (let i = skip; i < delta.samples.length; i++) {
      const s = delta.samples[i];
      d.t.push(s.t);
      d.x.push(val(s.pose[0])); d.y.push(val(s.pose[1])); d.z.push(val(s.pose[2]));
      const r = s.reference;
      d.xd.push(r ? val(r[0]) : null); d.yd.push(r ? val(r[1]) : null); d.zd.push(r ? val(r[2]) : null);
      d.e.push(val(s.e));
      const tr = s.truth;
      if (tr) d.hasTruth = true;
      d.xt.push(tr ? val(tr[0]) : null); d.yt.push(tr ? val(tr[1]) : null);
      d.eTrue.push(val(s.e_true));
      for (let j = 0; j < 8; j++) d.xi[j].push(s.xi_hat ? val(s.xi_hat[j]) : null);
      if (s.xi_true) d.xiTrue = s.xi_true;
    }
    st.next = Math.max(st.next, delta.from + delta.samples.length);
    const list = $("events");
    const eskip = Math.max(0, st.nextEvent - delta.events_from);
    for (let i = eskip; i < delta.events.length; i++) {
      const ev = delta.events[i];
      const li = document.createElement("li");
      const k = document.createElement("span");
      k.className = "kind";
      k.textContent = (isFinite(ev.t_s) && ev.t_s !== null ? ev.t_s.toFixed(1) + " s " : "") + ev.kind;
      li.appendChild(k);
      li.appendChild(document.createTextNode(ev.text));
      list.appendChild(li);
      list.scrollTop = list.scrollHeight;
    }
    st.nextEvent = Math.max(st.nextEvent, delta.events_from + delta.events.length);
    schedule();
  }

  function live() {
    const es = new EventSource("/api/stream");
    es.addEventListener("update", (m) => {
      const delta = JSON.parse(m.data);
      apply(delta);
      if (delta.closed) es.close();
    });
    es.onerror = () => {
      // The program ended (or restarts): keep what was drawn.
      if (st.closed) es.close();
      $("phase").textContent = st.closed ? st.phase : "disconnected";
      $("phase").classList.add("ended");
    };
  }

  function start(info) {
    st.info = info;
    window.quadapt.mode = info.mode;
    $("mode").textContent = info.mode;
    $("title").textContent = info.title || "";
    $("r-src").textContent = info.source || "";
    document.title = "quadapt " + info.mode + ": " + (info.title || "");
    $("xi-note").textContent = info.xi_true ? "(dashed: the plant's true xi)" : info.xi_identified ? "(dashed: identified xi)" : "";
    makeAlt(); makeErr(); makeXi();
    $("elog").addEventListener("change", () => { makeErr(); schedule(); });
    // Resized in place: what is drawn stays drawn (a full-page screenshot resizes too).
    window.addEventListener("resize", () => {
      charts.alt.setSize({ width: width($("alt")), height: 180 });
      charts.err.setSize({ width: width($("err")), height: 180 });
      charts.xi.forEach((u) => u.setSize({ width: xiWidth(), height: 130 }));
      drawXY();
    });
    redraw();
    if (info.mode === "replay") {
      fetch("/api/replay").then((r) => r.json()).then(apply);
    } else {
      live();
    }
  }

  fetch("/api/info").then((r) => r.json()).then(start);
})();
