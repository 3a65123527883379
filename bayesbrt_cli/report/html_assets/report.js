/* bayesbrt HTML report: the index's interaction table and the interaction pages' panels.
   Plain JavaScript and canvas, no library, no network: every page holds its data as JSON. */
"use strict";

(function () {
  function readJson(id) {
    var el = document.getElementById(id);
    return el ? JSON.parse(el.textContent) : null;
  }

  function fmt(v, digits) {
    if (v === null || v === undefined || !isFinite(v)) return "";
    return Number(v).toFixed(digits);
  }

  function swatch(colour) {
    var s = document.createElement("span");
    s.className = "swatch";
    s.style.background = colour;
    return s;
  }

  /* ---------------------------------------------------------------- the index */

  function initIndex(data) {
    var table = document.getElementById("interaction-table");
    var monitors = data.monitors;
    var columns = [
      { key: "scenario", label: "scenario", text: true },
      { key: "interaction_id", label: "interaction", text: true },
      { key: "duration_s", label: "duration (s)", digits: 1 },
    ];
    var groups = [
      ["area", "area m^2", 1],
      ["oc", "OC %", 1],
      ["breach", "breach step", 0],
      ["miss", "miss %", 1],
    ];
    groups.forEach(function (g) {
      monitors.forEach(function (m) {
        columns.push({ key: g[0] + "/" + m.name, label: g[1], monitor: m, digits: g[2] });
      });
    });
    var head = document.createElement("thead");
    var hr = document.createElement("tr");
    columns.forEach(function (c, i) {
      var th = document.createElement("th");
      if (c.monitor) {
        th.appendChild(swatch(c.monitor.colour));
        th.title = c.monitor.label;
      }
      th.appendChild(document.createTextNode(c.label + (c.monitor ? " " + c.monitor.label : "")));
      th.dataset.column = String(i);
      hr.appendChild(th);
    });
    head.appendChild(hr);
    table.appendChild(head);
    var body = document.createElement("tbody");
    table.appendChild(body);

    var select = document.getElementById("scenario");
    var scenarios = [];
    data.rows.forEach(function (r) {
      if (scenarios.indexOf(r.scenario) < 0) scenarios.push(r.scenario);
    });
    scenarios.forEach(function (s) {
      var o = document.createElement("option");
      o.value = s;
      o.textContent = s;
      select.appendChild(o);
    });
    var filter = document.getElementById("filter");
    var violatedOnly = document.getElementById("violated-only");
    var count = document.getElementById("count");
    var sortColumn = -1, sortDir = 1;

    function value(row, c) {
      var v = row[c.key];
      return v === undefined ? null : v;
    }

    function render() {
      var text = filter.value.trim().toLowerCase();
      var rows = data.rows.filter(function (r) {
        if (select.value && r.scenario !== select.value) return false;
        if (violatedOnly.checked && !r.violated) return false;
        if (text && (r.scenario + " " + r.interaction_id).toLowerCase().indexOf(text) < 0) return false;
        return true;
      });
      if (sortColumn >= 0) {
        var c = columns[sortColumn];
        rows.sort(function (a, b) {
          var x = value(a, c), y = value(b, c);
          if (x === null && y === null) return 0;
          if (x === null) return 1; // missing values last either way
          if (y === null) return -1;
          if (c.text) return sortDir * String(x).localeCompare(String(y), undefined, { numeric: true });
          return sortDir * (x - y);
        });
      }
      body.textContent = "";
      var fragment = document.createDocumentFragment();
      rows.forEach(function (r) {
        var tr = document.createElement("tr");
        tr.dataset.href = "interactions/" + r.page + ".html";
        columns.forEach(function (c) {
          var td = document.createElement("td");
          var v = value(r, c);
          if (c.key === "interaction_id") {
            // the id without its scenario's prefix (the first column gives the scenario)
            var prefix = r.scenario + "/", a = document.createElement("a");
            a.href = tr.dataset.href;
            a.textContent = String(v).indexOf(prefix) === 0 ? String(v).slice(prefix.length) : v;
            td.title = v;
            td.appendChild(a);
          } else {
            td.textContent = c.text ? v : fmt(v, c.digits);
          }
          if (c.key.indexOf("breach/") === 0 && v !== null) td.className = "violated";
          tr.appendChild(td);
        });
        fragment.appendChild(tr);
      });
      body.appendChild(fragment);
      count.textContent = rows.length + " of " + data.rows.length + " interactions";
      Array.prototype.forEach.call(hr.children, function (th, i) {
        th.className = i === sortColumn ? (sortDir > 0 ? "sorted-asc" : "sorted-desc") : "";
      });
    }

    hr.addEventListener("click", function (e) {
      var th = e.target.closest("th");
      if (!th) return;
      var i = Number(th.dataset.column);
      sortDir = i === sortColumn ? -sortDir : 1;
      sortColumn = i;
      render();
    });
    body.addEventListener("click", function (e) {
      var tr = e.target.closest("tr");
      if (tr && tr.dataset.href && !e.target.closest("a")) window.location.href = tr.dataset.href;
    });
    [filter, select, violatedOnly].forEach(function (el) {
      el.addEventListener("input", render);
      el.addEventListener("change", render);
    });
    render();
  }

  /* ---------------------------------------------------------------- drawing helpers */

  function niceTicks(lo, hi, n) {
    if (!(hi > lo)) { hi = lo + 1; }
    var raw = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
    var step = [1, 2, 5, 10].map(function (k) { return k * mag; }).find(function (s) { return s >= raw; });
    var out = [];
    for (var v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * step; v += step) out.push(v);
    return out;
  }

  /* A plot area in a canvas: data (x, y) -> pixels; equal keeps the aspect of the data. */
  function Frame(canvas, xr, yr, opts) {
    opts = opts || {};
    var ctx = canvas.getContext("2d");
    var m = { l: 52, r: opts.right || 12, t: 10, b: 34 };
    var w = canvas.width - m.l - m.r, h = canvas.height - m.t - m.b;
    if (opts.equal) {
      var sx = w / (xr[1] - xr[0]), sy = h / (yr[1] - yr[0]), s = Math.min(sx, sy);
      var cx = (xr[0] + xr[1]) / 2, cy = (yr[0] + yr[1]) / 2;
      xr = [cx - w / s / 2, cx + w / s / 2];
      yr = [cy - h / s / 2, cy + h / s / 2];
    }
    this.ctx = ctx; this.m = m; this.w = w; this.h = h; this.xr = xr; this.yr = yr;
    this.canvas = canvas;
    ctx.clearRect(0, 0, canvas.width, canvas.height);
  }
  Frame.prototype.X = function (x) { return this.m.l + (x - this.xr[0]) / (this.xr[1] - this.xr[0]) * this.w; };
  Frame.prototype.Y = function (y) { return this.m.t + this.h - (y - this.yr[0]) / (this.yr[1] - this.yr[0]) * this.h; };
  Frame.prototype.scale = function () { return this.w / (this.xr[1] - this.xr[0]); };
  Frame.prototype.clip = function () {
    this.ctx.save();
    this.ctx.beginPath();
    this.ctx.rect(this.m.l, this.m.t, this.w, this.h);
    this.ctx.clip();
  };
  Frame.prototype.unclip = function () { this.ctx.restore(); };
  Frame.prototype.axes = function (xlabel, ylabel) {
    var ctx = this.ctx, self = this;
    ctx.save();
    ctx.strokeStyle = "#999"; ctx.fillStyle = "#333"; ctx.lineWidth = 1;
    ctx.font = "11px system-ui, sans-serif";
    ctx.strokeRect(this.m.l, this.m.t, this.w, this.h);
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    niceTicks(this.xr[0], this.xr[1], 6).forEach(function (v) {
      var x = self.X(v);
      ctx.beginPath(); ctx.moveTo(x, self.m.t + self.h); ctx.lineTo(x, self.m.t + self.h + 4); ctx.stroke();
      ctx.fillText(+v.toFixed(6), x, self.m.t + self.h + 5);
    });
    ctx.textAlign = "right"; ctx.textBaseline = "middle";
    niceTicks(this.yr[0], this.yr[1], 5).forEach(function (v) {
      var y = self.Y(v);
      ctx.beginPath(); ctx.moveTo(self.m.l - 4, y); ctx.lineTo(self.m.l, y); ctx.stroke();
      ctx.fillText(+v.toFixed(6), self.m.l - 6, y);
    });
    ctx.textAlign = "center"; ctx.textBaseline = "bottom";
    ctx.fillText(xlabel, this.m.l + this.w / 2, this.canvas.height - 2);
    ctx.save();
    ctx.translate(12, this.m.t + this.h / 2); ctx.rotate(-Math.PI / 2);
    ctx.textBaseline = "middle";
    ctx.fillText(ylabel, 0, 0);
    ctx.restore();
    ctx.restore();
  };
  Frame.prototype.line = function (xs, ys, style, width, dash) {
    var ctx = this.ctx, started = false;
    ctx.save();
    ctx.strokeStyle = style; ctx.lineWidth = width || 1.5; ctx.setLineDash(dash || []);
    ctx.beginPath();
    for (var i = 0; i < xs.length; i++) {
      if (xs[i] === null || ys[i] === null) { started = false; continue; }
      if (started) ctx.lineTo(this.X(xs[i]), this.Y(ys[i]));
      else { ctx.moveTo(this.X(xs[i]), this.Y(ys[i])); started = true; }
    }
    ctx.stroke();
    ctx.restore();
  };
  Frame.prototype.car = function (x, y, psi, size, fill, stroke) {
    var ctx = this.ctx, l = size[0] / 2, w = size[1] / 2, c = Math.cos(psi), s = Math.sin(psi), self = this;
    var pts = [[l, w], [-l, w], [-l, -w], [l, -w]].map(function (p) {
      return [self.X(x + p[0] * c - p[1] * s), self.Y(y + p[0] * s + p[1] * c)];
    });
    ctx.save();
    ctx.beginPath();
    pts.forEach(function (p, i) { if (i) ctx.lineTo(p[0], p[1]); else ctx.moveTo(p[0], p[1]); });
    ctx.closePath();
    ctx.fillStyle = fill; ctx.globalAlpha = 0.75; ctx.fill();
    ctx.globalAlpha = 1; ctx.strokeStyle = stroke || "#222"; ctx.lineWidth = 1; ctx.stroke();
    // the heading: a tick from the centre to the front
    ctx.beginPath(); ctx.moveTo(this.X(x), this.Y(y));
    ctx.lineTo(this.X(x + l * c), this.Y(y + l * s)); ctx.stroke();
    ctx.restore();
  };
  Frame.prototype.vline = function (x, style, width, dash) {
    var ctx = this.ctx;
    ctx.save();
    ctx.strokeStyle = style; ctx.lineWidth = width || 1; ctx.setLineDash(dash || []);
    ctx.beginPath(); ctx.moveTo(this.X(x), this.m.t); ctx.lineTo(this.X(x), this.m.t + this.h); ctx.stroke();
    ctx.restore();
  };

  function extent(arrays, pad) {
    var lo = Infinity, hi = -Infinity;
    arrays.forEach(function (a) {
      (a || []).forEach(function (v) { if (v !== null && isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } });
    });
    if (!isFinite(lo)) { lo = 0; hi = 1; }
    if (hi - lo < 1e-9) { lo -= 0.5; hi += 0.5; }
    var p = (hi - lo) * (pad || 0.05);
    return [lo - p, hi + p];
  }

  /* ---------------------------------------------------------------- an interaction */

  function initInteraction(data) {
    var legendEl = document.getElementById("legend");
    var monitors = data.legend;
    var byName = {};
    monitors.forEach(function (m) { byName[m.name] = m; });
    var n = data.steps.length;
    var slider = document.getElementById("step-slider");
    var label = document.getElementById("step-label");
    var play = document.getElementById("play");
    slider.max = String(Math.max(n - 1, 0));
    var frames = data.frames;
    var maps = window.BAYESBRT_MAPS || {};
    var map = maps[data.scenario];

    var facts = document.getElementById("facts");
    var f = data.facts, parts = [data.scenario, f.n_steps + " steps"];
    if (f.duration_s !== null) parts.push(fmt(f.duration_s, 1) + " s");
    Object.keys(f.breaches).forEach(function (m) {
      parts.push((byName[m] ? byName[m].label : m) + " breached at step " + data.steps[f.breaches[m]]);
    });
    if (!Object.keys(f.breaches).length) parts.push("no monitor breached");
    parts.forEach(function (p) { var s = document.createElement("span"); s.textContent = p; facts.appendChild(s); });

    monitors.forEach(function (m) {
      var d = document.createElement("div");
      d.appendChild(swatch(m.colour));
      var e = data.monitors[m.name];
      var extra = e && e.breach !== null ? " (breach at step " + data.steps[e.breach] + ", marked x)" : "";
      d.appendChild(document.createTextNode((m.legend || m.label) + extra));
      legendEl.appendChild(d);
    });
    [["#555", "robot (ego car)"], ["#8c564b", "human (the other car)"], ["#000", "the driver's applied control (box panels)"]].forEach(function (p) {
      var d = document.createElement("div");
      d.appendChild(swatch(p[0]));
      d.appendChild(document.createTextNode(p[1]));
      legendEl.appendChild(d);
    });
    var note = document.createElement("p");
    note.className = "note";
    note.textContent = "Box panels: the band is the bank entry a monitor looked up (the BRT guards against it), the dashed lines the box it asked for; ticks at the bottom mark box-miss steps. Slice panel: {V <= level} of each monitor's entry at the step's (psi_rel, vR, vH), filled, its boundary drawn; a monitor past its breach has no slice.";
    legendEl.appendChild(note);

    var t = data.t;
    var tRange = extent([t], 0.01);
    if (frames) tRange = [Math.min(tRange[0], t[0]), Math.max(tRange[1], t[n - 1])];

    function expand(runs) {
      // [value, count, value, count, ...] -> the values
      var out = [];
      for (var r = 0; r < runs.length; r += 2) for (var c = 0; c < runs[r + 1]; c++) out.push(runs[r]);
      return out;
    }
    function series(m, key, k) {
      var e = data.monitors[m], out = new Array(n).fill(null);
      expand(e[key][k]).forEach(function (v, i) { out[e.start + i] = v; });
      return out;
    }

    /* the map and both cars' tracks, world frame */
    var mapView = null;
    if (frames) {
      var xs = frames.robot_x.concat(frames.human_x), ys = frames.robot_y.concat(frames.human_y);
      mapView = [extent([xs], 0.15), extent([ys], 0.15)];
    } else if (data.paths.robot || data.paths.human) {
      var px = [], py = [];
      Object.keys(data.paths).forEach(function (k) { px = px.concat(data.paths[k][0]); py = py.concat(data.paths[k][1]); });
      mapView = [extent([px], 0.1), extent([py], 0.1)];
    }

    function drawMap(i) {
      var canvas = document.getElementById("map");
      if (!mapView) {
        var ctx = canvas.getContext("2d");
        ctx.clearRect(0, 0, canvas.width, canvas.height);
        ctx.fillText("no tracks: the replay's ingest folder was not found", 20, 30);
        return;
      }
      var fr = new Frame(canvas, mapView[0], mapView[1], { equal: true });
      fr.clip();
      var ctx2 = fr.ctx, drawn = 0;
      if (map) {
        ctx2.save();
        ctx2.fillStyle = "#ececec"; ctx2.strokeStyle = "#b5b5b5"; ctx2.lineWidth = 0.8;
        map.outlines.forEach(function (o) {
          // drawn where its bounding box meets the view: a long lanelet may cross the view
          // with every vertex outside it
          var x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
          for (var k = 0; k < o.length; k += 2) {
            x0 = Math.min(x0, o[k]); x1 = Math.max(x1, o[k]);
            y0 = Math.min(y0, o[k + 1]); y1 = Math.max(y1, o[k + 1]);
          }
          if (x1 < fr.xr[0] || x0 > fr.xr[1] || y1 < fr.yr[0] || y0 > fr.yr[1]) return;
          drawn++;
          ctx2.beginPath();
          for (var j = 0; j < o.length; j += 2) {
            if (j) ctx2.lineTo(fr.X(o[j]), fr.Y(o[j + 1])); else ctx2.moveTo(fr.X(o[j]), fr.Y(o[j + 1]));
          }
          ctx2.closePath(); ctx2.fill(); ctx2.stroke();
        });
        ctx2.restore();
      }
      canvas.dataset.outlines = String(drawn);
      if (data.paths.robot) fr.line(data.paths.robot[0], data.paths.robot[1], "#555", 1, [5, 4]);
      if (data.paths.human) fr.line(data.paths.human[0], data.paths.human[1], "#8c564b", 1, [5, 4]);
      if (frames) {
        fr.line(frames.robot_x, frames.robot_y, "#555", 1.8);
        fr.line(frames.human_x, frames.human_y, "#8c564b", 1.8);
        var k = frames.of_step[i];
        if (k !== null && k !== undefined) {
          fr.car(frames.robot_x[k], frames.robot_y[k], frames.robot_psi[k], data.sizes.robot, "#777");
          fr.car(frames.human_x[k], frames.human_y[k], frames.human_psi[k], data.sizes.human, "#8c564b");
          canvas.dataset.marker = frames.human_x[k] + "," + frames.human_y[k];
        }
      }
      fr.unclip();
      fr.axes("x (m, the recording's frame)", "y (m)");
    }

    /* the BRT slices at the chosen step nearest the slider's */
    var sl = data.slices, decoded = {};
    function plane(m, k) {
      var key = m + "/" + k;
      if (!(key in decoded)) {
        var b64 = sl.planes[m][k];
        if (b64 === null) { decoded[key] = null; } else {
          var bin = atob(b64), arr = new Int8Array(bin.length);
          for (var j = 0; j < bin.length; j++) arr[j] = (bin.charCodeAt(j) << 24) >> 24;
          decoded[key] = arr;
        }
      }
      return decoded[key];
    }

    function contour(fr, arr, nx, ny, x0, dx, y0, dy, colour, width) {
      // marching squares at 0 over the (px, py) nodes, px-major codes
      var ctx = fr.ctx;
      function v(ix, iy) { return arr[ix * ny + iy]; }
      ctx.save();
      ctx.strokeStyle = colour; ctx.lineWidth = width; ctx.lineCap = "round";
      ctx.beginPath();
      for (var ix = 0; ix < nx - 1; ix++) {
        for (var iy = 0; iy < ny - 1; iy++) {
          var c = [[ix, iy], [ix + 1, iy], [ix + 1, iy + 1], [ix, iy + 1]];
          var pts = [];
          for (var e = 0; e < 4; e++) {
            var a = c[e], b = c[(e + 1) % 4], va = v(a[0], a[1]), vb = v(b[0], b[1]);
            if ((va <= 0) !== (vb <= 0)) {
              var s = va / (va - vb);
              pts.push([x0 + (a[0] + s * (b[0] - a[0])) * dx, y0 + (a[1] + s * (b[1] - a[1])) * dy]);
            }
          }
          for (var p = 0; p + 1 < pts.length; p += 2) {
            ctx.moveTo(fr.X(pts[p][0]), fr.Y(pts[p][1]));
            ctx.lineTo(fr.X(pts[p + 1][0]), fr.Y(pts[p + 1][1]));
          }
        }
      }
      ctx.stroke();
      ctx.restore();
    }

    function sliceIndex(i) {
      var s = data.steps[i], best = 0;
      sl.steps.forEach(function (c, k) { if (Math.abs(c - s) < Math.abs(sl.steps[best] - s)) best = k; });
      return best;
    }

    function drawSlice(i) {
      var canvas = document.getElementById("slice"), text = document.getElementById("slice-label");
      if (!sl) {
        var ctx0 = canvas.getContext("2d");
        ctx0.clearRect(0, 0, canvas.width, canvas.height);
        ctx0.fillText("no BRT slices: the replay's bank was not found", 20, 30);
        text.textContent = "";
        return;
      }
      var nx = sl.px[2], ny = sl.py[2], x0 = sl.px[0], dx = sl.px[1], y0 = sl.py[0], dy = sl.py[1];
      var fr = new Frame(canvas, [x0, x0 + (nx - 1) * dx], [y0, y0 + (ny - 1) * dy], { equal: true });
      var k = sliceIndex(i), ctx = fr.ctx, cell = fr.scale();
      fr.clip();
      var absent = [];
      Object.keys(sl.planes).forEach(function (m, order) {
        var arr = plane(m, k), colour = byName[m] ? byName[m].colour : "#666";
        if (!arr) { absent.push(byName[m] ? byName[m].label : m); return; }
        ctx.save();
        ctx.fillStyle = colour; ctx.globalAlpha = 0.13;
        for (var ix = 0; ix < nx; ix++) {
          for (var iy = 0; iy < ny; iy++) {
            if (arr[ix * ny + iy] <= 0) {
              ctx.fillRect(fr.X(x0 + (ix - 0.5) * dx), fr.Y(y0 + (iy + 0.5) * dy), dx * cell + 0.5, dy * cell + 0.5);
            }
          }
        }
        ctx.restore();
        // wide lines first, so that monitors with the same set stay visible
        contour(fr, arr, nx, ny, x0, dx, y0, dy, colour, Math.max(4 - 1.2 * order, 1.2));
      });
      fr.car(0, 0, 0, data.sizes.robot || [4.6, 1.8], "#777");
      var r = data.rel;
      fr.car(r.px[i], r.py[i], r.psi[i], data.sizes.human || [4.6, 1.8], "#8c564b");
      canvas.dataset.marker = r.px[i] + "," + r.py[i];
      fr.unclip();
      fr.axes("px (m, robot frame, x along its heading)", "py (m)");
      var j = data.steps.indexOf(sl.steps[k]);
      text.textContent = "slice of step " + sl.steps[k] + " (t = " + fmt(t[j], 1) + " s; slices at steps " +
        sl.steps.join(", ") + "): psi_rel " + fmt(r.psi[j], 2) + " rad, vR " + fmt(r.v_r[j], 1) +
        " m/s, vH " + fmt(r.v_h[j], 1) + " m/s; the human car at the slider's step" +
        (absent.length ? "; no slice (past the breach): " + absent.join(", ") : "");
    }

    /* time panels */
    function timeFrame(canvas, yr, right) {
      return new Frame(canvas, tRange, yr, { right: right || 12 });
    }
    function marks(fr, i) {
      monitors.forEach(function (m) {
        var e = data.monitors[m.name];
        if (e && e.breach !== null) fr.vline(t[e.breach], m.colour, 1.2, [3, 3]);
      });
      fr.vline(t[i], "#000", 1.5);
      fr.canvas.dataset.marker = String(t[i]);
    }

    var beliefMonitor = ["bayes"].concat(Object.keys(data.monitors)).find(function (m) {
      return data.monitors[m] && data.monitors[m].belief;
    });
    function beliefColour(r, b) {
      var hues = [210, 28, 120, 280, 0, 180];
      var nb = data.betas.length, light = 30 + 45 * (nb > 1 ? b / (nb - 1) : 0);
      return "hsl(" + hues[r % hues.length] + ",65%," + light + "%)";
    }
    function drawBelief(i) {
      var canvas = document.getElementById("belief");
      var fr = timeFrame(canvas, [0, 1], 130);
      var ctx = fr.ctx;
      if (!beliefMonitor) {
        ctx.fillText("no monitor recorded a belief", 80, 40);
        fr.axes("time (s)", "P(role, beta)");
        return;
      }
      var e = data.monitors[beliefMonitor], nb = data.betas.length, cum = null;
      var idx = e.belief[0].map(function (_, k) { return e.start + k; });
      var cells = [];
      data.roles.forEach(function (role, r) { data.betas.forEach(function (beta, b) { cells.push([r, b]); }); });
      fr.clip();
      cells.forEach(function (c, k) {
        var col = e.belief[c[0] * nb + c[1]];
        var lo = cum || col.map(function () { return 0; });
        var hi = col.map(function (v, j) { return lo[j] + v; });
        ctx.save();
        ctx.beginPath();
        idx.forEach(function (s, j) { var x = fr.X(t[s]), y = fr.Y(hi[j]); if (j) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
        for (var j = idx.length - 1; j >= 0; j--) ctx.lineTo(fr.X(t[idx[j]]), fr.Y(lo[j]));
        ctx.closePath();
        ctx.fillStyle = beliefColour(c[0], c[1]); ctx.fill();
        ctx.restore();
        cum = hi;
      });
      fr.unclip();
      marks(fr, i);
      fr.axes("time (s)", "P(role, beta), stacked");
      ctx.save();
      ctx.font = "11px system-ui, sans-serif"; ctx.textBaseline = "middle";
      var lx = canvas.width - 122;
      ctx.fillStyle = "#333";
      ctx.fillText((byName[beliefMonitor] ? byName[beliefMonitor].label : beliefMonitor) + " belief", lx, 16);
      cells.slice().reverse().forEach(function (c, k) {
        var y = 34 + 16 * k;
        ctx.fillStyle = beliefColour(c[0], c[1]); ctx.fillRect(lx, y - 6, 12, 12);
        ctx.fillStyle = "#333";
        ctx.fillText(data.roles[c[0]] + ", beta " + data.betas[c[1]], lx + 16, y);
      });
      ctx.restore();
    }

    function drawBoxes(id, key, driverKey, ylabel, i) {
      var canvas = document.getElementById(id);
      var all = [];
      Object.keys(data.monitors).forEach(function (m) {
        all.push(series(m, "entry_" + key, 0), series(m, "entry_" + key, 1), series(m, key, 0), series(m, key, 1));
      });
      if (frames) all.push(frames[driverKey]);
      var fr = timeFrame(canvas, extent(all, 0.06));
      var ctx = fr.ctx;
      fr.clip();
      monitors.forEach(function (m, order) {
        var e = data.monitors[m.name];
        if (!e) return;
        var lo = series(m.name, "entry_" + key, 0), hi = series(m.name, "entry_" + key, 1);
        ctx.save();
        ctx.fillStyle = m.colour; ctx.globalAlpha = 0.1;
        ctx.beginPath();
        var first = true;
        for (var j = 0; j < n; j++) {
          if (lo[j] === null) continue;
          var x0 = fr.X(t[j]), x1 = fr.X(j + 1 < n ? t[j + 1] : t[j]);
          ctx.rect(x0, fr.Y(hi[j]), Math.max(x1 - x0, 1), fr.Y(lo[j]) - fr.Y(hi[j]));
          first = false;
        }
        if (!first) ctx.fill();
        ctx.restore();
        fr.line(t, lo, m.colour, 1.4);
        fr.line(t, hi, m.colour, 1.4);
        fr.line(t, series(m.name, key, 0), m.colour, 1, [4, 3]);
        fr.line(t, series(m.name, key, 1), m.colour, 1, [4, 3]);
        ctx.save();
        ctx.strokeStyle = m.colour; ctx.lineWidth = 1.5;
        e.miss.forEach(function (s) {
          var x = fr.X(t[s]), y = fr.m.t + fr.h - 3 - 5 * order;
          ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(x, y - 4); ctx.stroke();
        });
        if (e.breach !== null) {
          var bx = fr.X(t[e.breach]), by = fr.Y(hi[e.breach]);
          ctx.beginPath(); ctx.moveTo(bx - 5, by - 5); ctx.lineTo(bx + 5, by + 5);
          ctx.moveTo(bx - 5, by + 5); ctx.lineTo(bx + 5, by - 5); ctx.stroke();
        }
        ctx.restore();
      });
      if (frames) fr.line(frames.t, frames[driverKey], "#000", 1.6);
      fr.unclip();
      marks(fr, i);
      fr.axes("time (s)", ylabel);
    }

    function setStep(i) {
      i = Math.max(0, Math.min(n - 1, i | 0));
      slider.value = String(i);
      document.body.dataset.step = String(data.steps[i]);
      label.textContent = "step " + data.steps[i] + " (" + (i + 1) + " of " + n + "), t = " + fmt(t[i], 1) + " s";
      drawMap(i);
      drawSlice(i);
      drawBelief(i);
      drawBoxes("accel", "a", "accel", "human acceleration (m/s^2)", i);
      drawBoxes("yaw", "w", "yaw_rate", "human yaw rate (rad/s)", i);
    }

    var timer = null;
    function stop() { if (timer !== null) { clearInterval(timer); timer = null; } play.textContent = "play"; }
    play.addEventListener("click", function () {
      if (timer !== null) { stop(); return; }
      if (Number(slider.value) >= n - 1) setStep(0);
      play.textContent = "pause";
      timer = setInterval(function () {
        var next = Number(slider.value) + 1;
        if (next >= n) { stop(); return; }
        setStep(next);
      }, 100);
    });
    slider.addEventListener("input", function () { setStep(Number(slider.value)); });
    var first = Object.keys(f.breaches).length ? Math.min.apply(null, Object.values(f.breaches)) : 0;
    setStep(first);
  }

  var index = readJson("report-data");
  if (index) initIndex(index);
  var page = readJson("page-data");
  if (page) initInteraction(page);
})();
