// Rover web ground station: the page. Plain JavaScript, no build step.
//
// The server pushes the vehicle's state over a WebSocket (/ws) ten times a second; the
// page draws it (map, status, log) and sends actions as JSON POSTs to /api/... . The
// mission being edited lives here, as rows (waypoint, rtl, jump, raw); the server turns
// them into MAVLink mission items, and files into rows, with the project's own code.
// For tests and tools the page keeps its state in window.rover and in data- attributes
// of <body> (ready, server, mission-state).
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const TRAIL_POINTS = 600;
  const rover = {
    config: null,
    state: null,
    stateCount: 0, // states drawn
    received: 0, // states received (several may be drawn as one, the latest)
    rows: [],
    currentSeq: null,
    lastUpload: null,
    params: new Map(),
    paramsMeta: null,
    lagMs: [], // position shown vs the vehicle's SYSTEM_TIME clock
    ageMs: [], // position shown vs its arrival at the server
    wsOpen: false,
    fence: [], // rows of the fence plan: vertex (one inclusion polygon per run), raw
    rally: [], // rows of the rally plan: rally, raw
    plan: 0, // the plan being edited: 0 mission, 1 fence, 2 rally
    edited: [false, false, false], // changed by the user: an automatic download keeps off
    marks: {}, // ms since the page's navigation began: config, socket, state, ready, vehicle
  };
  window.rover = rover;
  function mark(name) {
    if (!(name in rover.marks)) rover.marks[name] = Math.round(performance.now());
  }

  // -- helpers ------------------------------------------------------------------------

  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") node.className = v;
      else if (k === "text") node.textContent = v;
      else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
      else node.setAttribute(k, v);
    }
    for (const c of children) node.append(c);
    return node;
  }

  let toastTimer = null;
  function toast(text, bad) {
    const t = $("toast");
    t.textContent = text;
    t.className = "toast" + (bad ? " bad" : "");
    clearTimeout(toastTimer);
    toastTimer = setTimeout(() => t.classList.add("hidden"), bad ? 6000 : 3000);
  }

  async function api(path, body) {
    let response;
    try {
      response = await fetch(path, {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify(body || {}),
        credentials: "same-origin",
      });
    } catch (error) {
      return { ok: false, error: "server unreachable" };
    }
    try {
      return await response.json();
    } catch (error) {
      return { ok: false, error: `HTTP ${response.status}` };
    }
  }

  function confirmBox(text) {
    return new Promise((resolve) => {
      $("confirm-text").textContent = text;
      $("confirm").classList.remove("hidden");
      const done = (value) => {
        $("confirm").classList.add("hidden");
        $("confirm-ok").onclick = null;
        $("confirm-cancel").onclick = null;
        resolve(value);
      };
      $("confirm-ok").onclick = () => done(true);
      $("confirm-cancel").onclick = () => done(false);
      $("confirm-ok").focus();
    });
  }

  function fmt(value, digits, unit) {
    if (value === null || value === undefined) return "—";
    return `${Number(value).toFixed(digits)}${unit ? " " + unit : ""}`;
  }

  // The heartbeat's age as the page says it: in whole seconds, "<1 s" while they come
  // on time (a vehicle's come at 1 Hz). Tenths changed at every state, and made the
  // browser redraw the screen from the bar to the Status tab, the map between them.
  function heartbeatAge(age) {
    if (age === null || age === undefined) return "—";
    return age < 1 ? "<1 s" : `${Math.floor(age)} s`;
  }

  // -- the map ------------------------------------------------------------------------

  let map, vehicleMarker, trail, homeMarker, missionLine, gotoMarker, gridLayer;
  let wpMarkers = [];
  let gridRefLat = 0;
  let centred = false;
  let gotoMode = false;
  let activeTab = "status";

  // A plain metric grid, drawn in the browser: the map a rover in a field gets when
  // the tiles cannot be reached (lines every 1, 2 or 5 x 10^n metres, at least ~40 px
  // apart, every fifth darker; the spacing is shown bottom left).
  function gridSpacingM(zoom) {
    const mPerPx = (156543.03392 * Math.cos((gridRefLat * Math.PI) / 180)) / 2 ** zoom;
    const want = mPerPx * 40;
    const exp = 10 ** Math.floor(Math.log10(want));
    for (const f of [1, 2, 5, 10]) if (f * exp >= want) return f * exp;
    return 10 * exp;
  }

  // Each tile is drawn once on a canvas and shown as an image of it: a canvas on the
  // page is a layer of its own that the browser hands to its compositor again at every
  // frame (twenty of them on a laptop's map, at every state drawn), an image is not.
  const MetricGrid = L.GridLayer.extend({
    createTile: function (coords) {
      const tile = document.createElement("canvas");
      const size = this.getTileSize();
      tile.width = size.x;
      tile.height = size.y;
      const ctx = tile.getContext("2d");
      ctx.fillStyle = "#e9ede9";
      ctx.fillRect(0, 0, size.x, size.y);
      const z = coords.z;
      const spacing = gridSpacingM(z);
      const dLat = spacing / 111320;
      const dLon = spacing / (111320 * Math.cos((gridRefLat * Math.PI) / 180));
      const nwPoint = coords.scaleBy(size);
      const nw = map.unproject(nwPoint, z);
      const se = map.unproject(nwPoint.add(size), z);
      const line = (index, x0, y0, x1, y1) => {
        ctx.strokeStyle = index % 5 === 0 ? "#9aa89e" : "#cbd3cd";
        ctx.lineWidth = index % 5 === 0 ? 1.5 : 1;
        ctx.beginPath();
        ctx.moveTo(x0, y0);
        ctx.lineTo(x1, y1);
        ctx.stroke();
      };
      for (let i = Math.ceil(se.lat / dLat); i * dLat <= nw.lat; i++) {
        const y = map.project([i * dLat, nw.lng], z).y - nwPoint.y;
        line(Math.abs(i), 0, y, size.x, y);
      }
      for (let i = Math.ceil(nw.lng / dLon); i * dLon <= se.lng; i++) {
        const x = map.project([nw.lat, i * dLon], z).x - nwPoint.x;
        line(Math.abs(i), x, 0, x, size.y);
      }
      const img = document.createElement("img");
      img.className = "grid-tile";
      img.alt = "";
      img.src = tile.toDataURL();
      return img;
    },
  });

  let tilesOnline = null; // null: not known yet
  function updateGridLabel() {
    const offline = tilesOnline === false ? " (map tiles unreachable)" : "";
    $("grid-label").textContent = `grid ${gridSpacingM(map.getZoom())} m${offline}`;
    // "none": the station serves no tiles (--web-tiles none), the grid is the map.
    const none = !(rover.config && rover.config.tiles_url);
    document.body.dataset.tiles = none ? "none" : tilesOnline === null ? "unknown" : tilesOnline ? "online" : "offline";
  }

  // Online tiles over the grid while they load; at the first failure the layer goes
  // (no storm of failed requests in a field without internet) and one tile is tried
  // again every minute, the layer coming back when it loads.
  function addTiles(url) {
    const layer = L.tileLayer(url, {
      maxZoom: 22,
      maxNativeZoom: 19,
      attribution: rover.config.tiles_attribution,
      zIndex: 1,
    });
    layer.on("tileload", () => {
      if (tilesOnline !== true) {
        tilesOnline = true;
        updateGridLabel();
      }
    });
    layer.on("tileerror", () => {
      if (!map.hasLayer(layer)) return;
      tilesOnline = false;
      updateGridLabel();
      map.removeLayer(layer);
      setTimeout(() => probeTiles(url, layer), 60000);
    });
    layer.addTo(map);
  }

  function probeTiles(url, layer) {
    const probe = new Image();
    probe.onload = () => layer.addTo(map);
    probe.onerror = () => setTimeout(() => probeTiles(url, layer), 60000);
    probe.src = url.replace("{s}", "a").replace("{z}", "0").replace("{x}", "0").replace("{y}", "0").replace("{r}", "");
  }

  function vehicleIcon() {
    return L.divIcon({
      className: "vehicle-icon",
      iconSize: [34, 34],
      iconAnchor: [17, 17],
      html:
        '<svg viewBox="0 0 34 34"><path d="M17 2 L29 30 L17 23 L5 30 Z" ' +
        'fill="#d32f2f" stroke="#fff" stroke-width="2.5" stroke-linejoin="round"/></svg>',
    });
  }

  function wpIcon(label, current) {
    return L.divIcon({
      className: "",
      iconSize: [28, 28],
      iconAnchor: [14, 14],
      html: `<div class="wp-icon${current ? " current" : ""}">${label}</div>`,
    });
  }

  function initMap() {
    map = L.map("map", { zoomControl: true, attributionControl: true }).setView([0, 0], 2);
    rover.map = map; // for tools and tests
    gridLayer = new MetricGrid({ maxZoom: 22, zIndex: 0 });
    gridLayer.addTo(map);
    L.control.scale({ imperial: false }).addTo(map);
    trail = L.polyline([], { color: "#d32f2f", weight: 3, opacity: 0.6 }).addTo(map);
    missionLine = L.polyline([], { color: "#1d5fa8", weight: 3, dashArray: "6 6" }).addTo(map);
    map.on("zoomend", updateGridLabel);
    map.on("click", onMapClick);
    updateGridLabel();
  }

  async function onMapClick(event) {
    const { lat, lng } = event.latlng;
    if (gotoMode) {
      setGotoMode(false);
      const ok = await confirmBox(`Drive to ${lat.toFixed(6)}, ${lng.toFixed(6)} in GUIDED?`);
      if (!ok) return;
      if (gotoMarker) gotoMarker.remove();
      gotoMarker = L.marker([lat, lng], {
        icon: L.divIcon({ className: "goto-icon", iconSize: [22, 22] }),
        interactive: false,
      }).addTo(map);
      const reply = await api("/api/command", { action: "goto", lat: lat, lon: lng });
      toast(reply.ok ? "Going there (GUIDED)" : `Go here refused: ${reply.error}`, !reply.ok);
      return;
    }
    if (activeTab === "plan") {
      rover.edited[rover.plan] = true;
      if (rover.plan === 0) {
        rover.rows.push({ kind: "waypoint", lat: lat, lon: lng, alt_m: 0, hold_s: 0, radius_m: 0, speed_mps: null });
      } else currentRows().push({ kind: rover.plan === 1 ? "vertex" : "rally", lat: lat, lon: lng });
      renderPlan();
    }
  }

  function setGotoMode(on) {
    gotoMode = on;
    $("goto-btn").setAttribute("aria-pressed", on ? "true" : "false");
    $("map-hint").textContent = "Tap the map where the rover should go";
    $("map-hint").classList.toggle("hidden", !on);
  }

  // -- the mission editor -------------------------------------------------------------

  function rowLabel(row, number) {
    if (row.kind === "waypoint") return `${number}`;
    if (row.kind === "rtl") return "R";
    if (row.kind === "jump") return "J";
    return "•";
  }

  const PLAN_NAMES = ["mission", "fence", "rally"];
  function currentRows() {
    return [rover.rows, rover.fence, rover.rally][rover.plan];
  }
  function setRows(plan, rows) {
    if (plan === 0) rover.rows = rows;
    else if (plan === 1) rover.fence = rows;
    else rover.rally = rows;
  }

  // The fence (inclusion polygons from runs of vertex rows, circles from raw rows) and
  // the rally points; their markers can be dragged while that plan is edited.
  let fenceLayer = null;
  function drawFenceRally() {
    if (fenceLayer) fenceLayer.remove();
    fenceLayer = L.layerGroup().addTo(map);
    let run = [];
    const flush = () => {
      if (run.length) L.polygon(run, { color: "#c62828", weight: 2, fillOpacity: 0.05 }).addTo(fenceLayer);
      run = [];
    };
    const draggable = (row, plan, icon) => {
      const marker = L.marker([row.lat, row.lon], { icon: icon, draggable: rover.plan === plan });
      marker.on("dragend", () => {
        const p = marker.getLatLng();
        rover.edited[plan] = true;
        row.lat = p.lat;
        row.lon = p.lng;
        renderPlan();
      });
      marker.addTo(fenceLayer);
    };
    rover.fence.forEach((row, i) => {
      if (row.kind === "vertex") {
        run.push([row.lat, row.lon]);
        draggable(row, 1, L.divIcon({ className: "", iconSize: [14, 14], iconAnchor: [7, 7], html: '<div class="fence-icon"></div>' }));
        return;
      }
      flush();
      if (row.command === 5003 || row.command === 5004) {
        L.circle([row.lat, row.lon], { radius: row.p1, color: "#c62828", weight: 2, fillOpacity: 0.05,
          dashArray: row.command === 5004 ? "4 4" : null }).addTo(fenceLayer);
      }
    });
    flush();
    rover.rally.forEach((row) => {
      if (row.kind === "rally") {
        draggable(row, 2, L.divIcon({ className: "", iconSize: [24, 24], iconAnchor: [12, 12], html: '<div class="rally-icon">R</div>' }));
      }
    });
  }

  function drawPlanOnMap() {
    drawFenceRally();
    for (const m of wpMarkers) m.remove();
    wpMarkers = [];
    const points = [];
    const home = rover.state && rover.state.home;
    rover.rows.forEach((row, i) => {
      const hasPos = row.kind === "waypoint" || (row.kind === "raw" && row.has_position);
      if (row.kind === "rtl" && home) points.push([home.lat, home.lon]);
      if (!hasPos) return;
      points.push([row.lat, row.lon]);
      const marker = L.marker([row.lat, row.lon], {
        icon: wpIcon(rowLabel(row, i + 1), rover.currentSeq === i + 1),
        draggable: row.kind === "waypoint" && rover.plan === 0,
        title: `Row ${i + 1}`,
      });
      marker.on("dragend", () => {
        const p = marker.getLatLng();
        rover.edited[rover.plan] = true;
        row.lat = p.lat;
        row.lon = p.lng;
        renderPlan();
      });
      marker.addTo(map);
      wpMarkers.push(marker);
    });
    const start = home ? [[home.lat, home.lon]] : [];
    missionLine.setLatLngs(start.concat(points));
  }

  // The row (from 1) that holds mission item ``seq``: a waypoint with a speed is two
  // items (DO_CHANGE_SPEED, then the waypoint), every other row one; item 0 is home.
  // Only meaningful while the rows are what the vehicle holds.
  function seqToRow(seq) {
    let next = 1;
    for (let i = 0; i < rover.rows.length; i++) {
      const row = rover.rows[i];
      next += row.kind === "waypoint" && row.speed_mps !== null && row.speed_mps !== undefined ? 2 : 1;
      if (seq < next) return i + 1;
    }
    return null;
  }

  function numberField(row, key, label, placeholder) {
    const input = el("input", {
      type: "number",
      step: "any",
      inputmode: "decimal",
      value: row[key] === null || row[key] === undefined ? "" : String(row[key]),
      placeholder: placeholder || "",
      "data-key": key,
    });
    input.addEventListener("change", () => {
      rover.edited[rover.plan] = true;
      const text = input.value.trim();
      row[key] = text === "" ? (key === "speed_mps" ? null : 0) : Number(text);
    });
    return el("label", {}, label, input);
  }

  function renderPlan() {
    const list = $("plan-list");
    list.replaceChildren();
    for (const b of document.querySelectorAll("#plan-kind .btn")) {
      b.setAttribute("aria-pressed", Number(b.dataset.plan) === rover.plan ? "true" : "false");
    }
    for (const id of ["open-file-label", "save-plan-btn", "save-wpl-btn", "rtl-item-btn"]) {
      $(id).classList.toggle("hidden", rover.plan !== 0);
    }
    const rows = currentRows();
    rows.forEach((row, i) => {
      const number = i + 1;
      const del = el("button", { class: "btn del", "aria-label": `Delete row ${number}`, text: "✕" });
      del.addEventListener("click", () => {
        rover.edited[rover.plan] = true;
        rows.splice(i, 1);
        renderPlan();
      });
      let title;
      if (row.kind === "vertex") title = `${number}. Fence vertex`;
      else if (row.kind === "rally") title = `${number}. Rally point`;
      else if (row.kind === "waypoint") title = `${number}. Waypoint`;
      else if (row.kind === "rtl") title = `${number}. Return to launch`;
      else if (row.kind === "jump") title = `${number}. Jump to ${row.target} (×${row.repeat})`;
      else title = `${number}. Command ${row.command}`;
      const current = rover.plan === 0 && rover.currentSeq === number;
      const item = el("li", { class: current ? "current" : "", "data-row": String(number) },
        el("div", { class: "head" }, el("span", { class: "title", text: title }), del));
      if (row.kind === "waypoint") {
        item.append(
          el("div", { class: "fields" },
            numberField(row, "speed_mps", "Speed m/s", "—"),
            numberField(row, "hold_s", "Hold s"),
            numberField(row, "radius_m", "Radius m", "0: default")),
          el("div", { class: "hint", text: `${row.lat.toFixed(6)}, ${row.lon.toFixed(6)}` }));
      } else if (row.kind === "jump") {
        item.append(el("div", { class: "fields" }, numberField(row, "target", "Row"), numberField(row, "repeat", "Repeat")));
      } else if (row.kind === "vertex" || row.kind === "rally") {
        item.append(el("div", { class: "hint", text: `${row.lat.toFixed(6)}, ${row.lon.toFixed(6)}` }));
      }
      list.append(item);
    });
    drawPlanOnMap();
  }

  function planStatus(text, kind) {
    const s = $("plan-status");
    s.textContent = text;
    s.className = "status-line" + (kind ? " " + kind : "");
  }

  async function uploadPlan() {
    const plan = rover.plan;
    const rows = currentRows();
    if (!rows.length && plan === 0) {
      planStatus("Nothing to upload: tap the map to add waypoints.", "bad");
      return;
    }
    planStatus("Uploading…");
    const reply = await api("/api/mission/upload", { rows: rows, plan: plan });
    if (reply.ok) {
      const items = plan === 0 ? reply.items - 1 : reply.items; // a mission's home is item 0
      rover.lastUpload = { plan: plan, rows: rows.length, items: items };
      document.body.dataset.uploaded = String(reply.items);
      const noun = items === 1 ? "item" : "items";
      planStatus(`Uploaded ${items} ${noun}${plan ? ` (${PLAN_NAMES[plan]})` : ""}.`, "ok");
    } else {
      planStatus(`Upload failed: ${reply.error}`, "bad");
    }
  }

  // The vehicle's mission, shown when the page opens (unless the user edits first).
  async function autoDownload() {
    for (const plan of [0, 1, 2]) {
      const reply = await api("/api/mission/download", { plan: plan });
      if (reply.ok && !rover.edited[plan]) {
        setRows(plan, reply.rows);
        renderPlan();
        if (plan === 0) planStatus(`The vehicle's mission: ${reply.rows.length} rows.`);
      }
    }
  }

  async function downloadPlan() {
    planStatus("Downloading…");
    const plan = rover.plan;
    const reply = await api("/api/mission/download", { plan: plan });
    if (reply.ok) {
      rover.edited[plan] = false;
      setRows(plan, reply.rows);
      renderPlan();
      planStatus(`Downloaded ${reply.rows.length} rows.`, "ok");
    } else {
      planStatus(`Download failed: ${reply.error}`, "bad");
    }
  }

  async function openFile(file) {
    if (!file) return;
    if (file.size > 1000000) {
      planStatus("That file is too large for a mission.", "bad");
      return;
    }
    const text = await file.text();
    const reply = await api("/api/mission/parse", { name: file.name, text: text });
    if (reply.ok) {
      rover.edited[0] = true;
      rover.rows = reply.rows;
      renderPlan();
      fitPlan();
      planStatus(`Opened ${file.name}: ${reply.rows.length} rows (not uploaded yet).`, "ok");
    } else {
      planStatus(`Cannot open ${file.name}: ${reply.error}`, "bad");
    }
  }

  async function savePlan(format) {
    const reply = await api("/api/mission/format", { rows: rover.rows, format: format });
    if (!reply.ok) {
      planStatus(`Cannot save: ${reply.error}`, "bad");
      return;
    }
    const blob = new Blob([reply.text], { type: "text/plain" });
    const a = el("a", { href: URL.createObjectURL(blob), download: reply.name });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 1000);
    planStatus(`Saved ${reply.name}.`, "ok");
  }

  function fitPlan() {
    const pts = rover.rows.filter((r) => r.kind === "waypoint").map((r) => [r.lat, r.lon]);
    if (pts.length) map.fitBounds(L.latLngBounds(pts).pad(0.3), { maxZoom: 19 });
  }

  // -- actions ------------------------------------------------------------------------

  async function command(body, what) {
    const reply = await api("/api/command", body);
    toast(reply.ok ? `${what}: accepted` : `${what} refused: ${reply.error}`, !reply.ok);
    return reply;
  }

  async function armOrDisarm() {
    const armed = rover.state && rover.state.armed;
    const ok = await confirmBox(armed ? "Disarm the rover? Its motors stop." : "Arm the rover? It may move.");
    if (!ok) return;
    await command({ action: armed ? "disarm" : "arm" }, armed ? "Disarm" : "Arm");
  }

  // -- parameters ---------------------------------------------------------------------

  function paramStatus(text, kind) {
    const s = $("param-status");
    s.textContent = text;
    s.className = "status-line" + (kind ? " " + kind : "");
  }

  async function fetchParams() {
    paramStatus("Reading parameters…");
    const reply = await api("/api/params/fetch", {});
    if (!reply.params) {
      paramStatus(`Cannot read parameters: ${reply.error}`, "bad");
      return;
    }
    rover.params = new Map(reply.params.map((p) => [p.name, p]));
    rover.paramsMeta = reply.metadata;
    const note = reply.metadata ? "" : " (no descriptions for this vehicle)";
    paramStatus(reply.ok ? `${reply.params.length} parameters${note}.` : `${reply.params.length} parameters; ${reply.error}`, reply.ok ? "" : "bad");
    document.body.dataset.params = String(reply.params.length);
    renderParams();
  }

  function renderParams() {
    const query = $("param-search").value.trim().toUpperCase();
    const list = $("param-list");
    list.replaceChildren();
    let shown = 0;
    for (const p of rover.params.values()) {
      const text = (p.name + " " + (p.description || "")).toUpperCase();
      if (query && !text.includes(query)) continue;
      if (++shown > 200) break;
      list.append(paramRow(p));
    }
    if (shown > 200) list.append(el("p", { class: "hint", text: "More match: refine the search." }));
  }

  // A float32 from the wire shown as the number it stands for (1.7, not 1.70000005).
  function paramText(v) {
    return v === null || v === undefined ? "" : String(Number(Number(v).toPrecision(7)));
  }

  function paramRow(p) {
    const msg = el("span", { class: "msg" });
    let input;
    if (p.values && p.values.length) {
      input = el("select", { "aria-label": p.name });
      for (const [v, meaning] of p.values) {
        const option = el("option", { value: String(v), text: `${v}: ${meaning}` });
        if (v === p.value) option.selected = true;
        input.append(option);
      }
    } else {
      input = el("input", { type: "number", step: "any", value: paramText(p.value), "aria-label": p.name });
      if (p.min !== undefined) input.min = String(p.min);
      if (p.max !== undefined) input.max = String(p.max);
    }
    const setBtn = el("button", { class: "btn", text: "Set" });
    const readBtn = el("button", { class: "btn", text: "Read" });
    setBtn.addEventListener("click", async () => {
      const value = Number(input.value);
      if (input.value.trim() === "" || !Number.isFinite(value)) {
        msg.textContent = "not a number";
        msg.className = "msg bad";
        return;
      }
      msg.textContent = "setting…";
      msg.className = "msg";
      const reply = await api("/api/params/set", { name: p.name, value: value });
      if (reply.value !== null && reply.value !== undefined) {
        p.value = reply.value;
        input.value = paramText(reply.value);
      }
      msg.textContent = reply.ok ? `set to ${paramText(reply.value)}` : reply.error;
      msg.className = "msg " + (reply.ok ? "ok" : "bad");
    });
    input.addEventListener("keydown", (e) => { if (e.key === "Enter") setBtn.click(); });
    readBtn.addEventListener("click", async () => {
      msg.textContent = "reading…";
      msg.className = "msg";
      const reply = await api("/api/params/read", { name: p.name });
      if (reply.ok) {
        p.value = reply.value;
        input.value = paramText(reply.value);
        msg.textContent = `read ${paramText(reply.value)}`;
        msg.className = "msg ok";
      } else {
        msg.textContent = reply.error;
        msg.className = "msg bad";
      }
    });
    const range = p.min !== undefined ? `${p.min} … ${p.max}` : "";
    const meta = [p.units, range, p.type].filter(Boolean).join(" · ");
    return el("div", { class: "param", "data-name": p.name },
      el("div", { class: "name", text: p.name }),
      p.description ? el("div", { class: "meta", text: p.description }) : "",
      el("div", { class: "meta", text: meta }),
      el("div", { class: "edit" }, input, setBtn, readBtn, msg));
  }

  // -- the vehicle's logs (MAVLink's log protocol) -------------------------------------

  function logsStatus(text, kind) {
    const s = $("logs-status");
    s.textContent = text;
    s.className = "status-line" + (kind ? " " + kind : "");
  }

  function sizeText(bytes) {
    if (bytes >= 1048576) return `${(bytes / 1048576).toFixed(1)} MB`;
    if (bytes >= 1024) return `${(bytes / 1024).toFixed(0)} kB`;
    return `${bytes} B`;
  }

  async function listLogs() {
    logsStatus("Listing…");
    const reply = await api("/api/logs/list", {});
    const body = $("logs-table").tBodies[0];
    body.replaceChildren();
    if (!reply.ok) {
      logsStatus(`Cannot list the logs: ${reply.error}`, "bad");
      return;
    }
    logsStatus(reply.logs.length ? `${reply.logs.length} logs.` : "The vehicle has no logs.");
    document.body.dataset.logs = String(reply.logs.length);
    for (const log of reply.logs) {
      const when = log.time_utc ? new Date(log.time_utc * 1000).toISOString().slice(0, 16).replace("T", " ") : "—";
      const button = el("button", { class: "btn", text: "Download" });
      button.addEventListener("click", () => downloadLog(log, button));
      body.append(el("tr", { "data-log": String(log.id) },
        el("td", { text: `#${log.id}` }), el("td", { text: when }),
        el("td", { class: "size", text: sizeText(log.size) }), el("td", {}, button)));
    }
  }

  async function downloadLog(log, button) {
    button.disabled = true;
    logsStatus(`Downloading log ${log.id} (${sizeText(log.size)})…`);
    try {
      const response = await fetch("/api/logs/download", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ id: log.id }),
        credentials: "same-origin",
      });
      const type = response.headers.get("Content-Type") || "";
      if (!type.startsWith("application/octet-stream")) {
        const reply = await response.json();
        logsStatus(`Log ${log.id}: ${reply.error}`, "bad");
        return;
      }
      const blob = await response.blob();
      const a = el("a", { href: URL.createObjectURL(blob), download: `log-${log.id}.bin` });
      document.body.append(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(a.href), 1000);
      logsStatus(`Downloaded log ${log.id}: ${sizeText(blob.size)}.`, "ok");
    } catch (error) {
      logsStatus(`Log ${log.id}: the server is unreachable`, "bad");
    } finally {
      button.disabled = false;
    }
  }

  // -- live state ---------------------------------------------------------------------

  // Each state is drawn by changing only what differs from the last one drawn: a text,
  // a class or a data- attribute is written when its value changed (what each shows is
  // kept here, so nothing is read back from the DOM), the markers move when they moved,
  // the trail is trimmed in steps, and the Status tab is drawn only while it is shown
  // (the latest state, when it is opened). A written node costs style, layout and paint
  // for the frame; one left alone costs nothing.
  const shown = new Map(); // element id -> the text it shows
  function setText(id, text) {
    if (shown.get(id) === text) return;
    shown.set(id, text);
    $(id).textContent = text;
  }
  const classes = new Map(); // element id -> its className
  function setClass(id, name) {
    if (classes.get(id) === name) return;
    classes.set(id, name);
    $(id).className = name;
  }
  function setData(key, value) {
    if (document.body.dataset[key] !== value) document.body.dataset[key] = value;
  }

  function pill(id, text, kind) {
    setText(id, text);
    setClass(id, "pill" + (kind ? " " + kind : ""));
  }

  const TRAIL_STEP = 100; // a full trail loses its oldest points this many at a time
  let drawnHeading = null;
  let drawnSonar = null;

  function applyState(message) {
    const s = message.state;
    rover.state = s;
    rover.stateCount += 1;
    mark("state");
    const connected = s.connected;
    const age = s.heartbeat_age_s;
    pill("link-pill", connected ? `Link OK ${heartbeatAge(age)}` : s.sysid ? "Link lost" : "No vehicle", connected ? "ok" : "bad");
    pill("mode-pill", s.mode || "—", "");
    pill("armed-pill", s.armed === undefined ? "—" : s.armed ? "ARMED" : "Disarmed", s.armed ? "warn" : "");
    setText("arm-btn", s.armed ? "Disarm" : "Arm");
    setClass("arm-btn", s.armed ? "btn danger" : "btn");
    const sel = $("mode-select");
    if (s.mode_number !== undefined && document.activeElement !== sel && sel.value !== String(s.mode_number)) {
      sel.value = String(s.mode_number);
    }
    const lost = !!(s.sysid && !connected);
    if (lost) setText("link-banner", `Vehicle link lost: no heartbeat for ${heartbeatAge(age)}`);
    setClass("link-banner", lost ? "banner" : "banner hidden");
    setClass("failsafe-banner", s.failsafe ? "banner" : "banner hidden");
    if (activeTab === "status") drawStatus(s);
    const mission = s.mission;
    setData("missionState", mission ? mission.state : "");
    setData("missionSeq", mission ? String(mission.seq) : "");
    setData("mode", s.mode || "");
    setData("armed", s.armed ? "yes" : "no");
    const seq = mission && mission.state === "active" ? seqToRow(mission.seq) : null;
    if (seq !== rover.currentSeq) {
      rover.currentSeq = seq;
      if (activeTab === "plan") renderPlan();
      else drawPlanOnMap();
    }
    const pos = s.position;
    if (pos) {
      const ll = [pos.lat, pos.lon];
      if (!vehicleMarker) {
        vehicleMarker = L.marker(ll, { icon: vehicleIcon(), interactive: false, zIndexOffset: 1000 }).addTo(map);
        rover.vehicleMarker = vehicleMarker;
        mark("vehicle");
      } else {
        const at = vehicleMarker.getLatLng();
        if (at.lat !== pos.lat || at.lng !== pos.lon) vehicleMarker.setLatLng(ll);
      }
      // A tenth of a degree is the finest turn the marker shows.
      const heading = pos.heading_deg === null ? null : Math.round(pos.heading_deg * 10) / 10;
      if (heading !== null && heading !== drawnHeading) {
        const svg = vehicleMarker.getElement() && vehicleMarker.getElement().querySelector("svg");
        if (svg) {
          svg.style.transform = `rotate(${heading}deg)`;
          drawnHeading = heading;
        }
      }
      const points = trail.getLatLngs();
      const last = points[points.length - 1];
      if (!last || last.lat !== pos.lat || last.lng !== pos.lon) {
        if (points.length >= TRAIL_POINTS) trail.setLatLngs(points.slice(TRAIL_STEP).concat([ll]));
        else trail.addLatLng(ll);
      }
      if (!centred) {
        centred = true;
        if (gridRefLat !== pos.lat) {
          gridRefLat = pos.lat;
          gridLayer.redraw();
        }
        map.setView(ll, 18);
        // Tiles only once the map is where the rover is: no world view fetched first.
        if (rover.config && rover.config.tiles_url) addTiles(rover.config.tiles_url);
      }
      if (s.system_time) measureLag(pos, s.system_time);
      // The position's age in the server when sent, plus the message's time on the way:
      // how old the position shown is, from when it reached the ground station.
      if (pos.age_s !== null && message.unix_ms) {
        rover.ageMs.push(pos.age_s * 1000 + (Date.now() - message.unix_ms));
        if (rover.ageMs.length > 100) rover.ageMs.shift();
      }
    }
    if (s.home) {
      const hl = [s.home.lat, s.home.lon];
      if (!homeMarker) {
        homeMarker = L.marker(hl, {
          icon: L.divIcon({ className: "", iconSize: [26, 26], iconAnchor: [13, 13], html: '<div class="home-icon">H</div>' }),
          interactive: false,
        }).addTo(map);
        drawPlanOnMap();
      } else {
        const at = homeMarker.getLatLng();
        if (at.lat !== s.home.lat || at.lng !== s.home.lon) homeMarker.setLatLng(hl);
      }
    }
    if (message.texts.length) {
      const list = $("log-list");
      for (const line of message.texts) {
        const item = el("li", { class: `sev-${line.severity}`, text: `[${line.level}] ${line.text}` });
        list.prepend(item);
        if (line.severity <= 3) toast(line.text, true);
      }
      while (list.childElementCount > 300) list.lastChild.remove();
    }
    if (document.body.dataset.ready !== "yes" && connected) {
      document.body.dataset.ready = "yes";
      mark("ready");
      autoDownload();
    }
  }

  // The Status tab's list and radar, from state ``s``.
  function drawStatus(s) {
    const connected = s.connected;
    setText("st-vehicle", s.vehicle || "—");
    setText("st-link", connected ? `OK, last heartbeat ${heartbeatAge(s.heartbeat_age_s)} ago` : "—");
    setText("st-mode", s.mode || "—");
    setText("st-armed", s.armed === undefined ? "—" : s.armed ? "ARMED" : "disarmed");
    setText("st-gps", s.gps_text || "—");
    setText("st-ekf", s.estimator_text || "—");
    setText("st-battery", s.battery_text || "—");
    setText("st-speed", s.speed_mps === undefined ? "—" : fmt(s.speed_mps, 2, "m/s"));
    setText("st-xtrack", s.nav ? fmt(s.nav.xtrack_m, 2, "m") : "—");
    setText("st-wp", s.waypoint_text || "—");
    const mission = s.mission;
    setText("st-mission", mission ? `${mission.state}${mission.total ? ` (${mission.seq} / ${mission.total})` : ""}` : "—");
    const pos = s.position;
    if (pos) setText("st-pos", `${pos.lat.toFixed(7)}, ${pos.lon.toFixed(7)}`);
    // The radar is drawn again only when an echo, a range or the set of sonars changed.
    const sonar = s.sonar && s.sonar.length ? JSON.stringify(s.sonar) : "";
    if (sonar !== drawnSonar) {
      drawnSonar = sonar;
      drawRadar(s.sonar);
    }
  }

  // The sonar ring seen from above, forward up: one 45° sector per orientation (0 ahead,
  // clockwise), filled out to the echo (red within 1 m, orange within 2 m), a sector
  // with no echo drawn faint out to the sonar's range.
  function drawRadar(sonar) {
    const box = $("radar-box");
    if (!sonar || !sonar.length) {
      box.classList.add("hidden");
      return;
    }
    box.classList.remove("hidden");
    const canvas = $("radar");
    const ctx = canvas.getContext("2d");
    const c = canvas.width / 2;
    const range = Math.max(...sonar.map((s) => s.max_m), 0.5);
    const px = (c - 14) / range;
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.strokeStyle = "#cbd3cd";
    for (let r = 1; r <= range; r++) {
      ctx.beginPath();
      ctx.arc(c, c, r * px, 0, 2 * Math.PI);
      ctx.stroke();
    }
    for (const s of sonar) {
      const mid = (s.orientation * 45 * Math.PI) / 180 - Math.PI / 2;
      const d = s.distance_m === null ? s.max_m : s.distance_m;
      ctx.beginPath();
      ctx.moveTo(c, c);
      ctx.arc(c, c, d * px, mid - Math.PI / 8 + 0.03, mid + Math.PI / 8 - 0.03);
      ctx.closePath();
      ctx.fillStyle = s.distance_m === null ? "rgba(46,125,50,0.15)" : s.distance_m < 1 ? "#d32f2f" : s.distance_m < 2 ? "#f57c00" : "#2e7d32";
      ctx.fill();
      if (s.distance_m !== null) {
        ctx.fillStyle = "#1d2320";
        ctx.font = "11px system-ui, sans-serif";
        ctx.textAlign = "center";
        const lx = c + Math.cos(mid) * Math.min(d * px + 10, c - 8);
        const ly = c + Math.sin(mid) * Math.min(d * px + 10, c - 8) + 4;
        ctx.fillText(s.distance_m.toFixed(1), lx, ly);
      }
    }
    ctx.fillStyle = "#263238";
    ctx.beginPath();
    ctx.moveTo(c, c - 9);
    ctx.lineTo(c + 6, c + 7);
    ctx.lineTo(c - 6, c + 7);
    ctx.closePath();
    ctx.fill();
  }

  // How far the position shown lags the vehicle's clock: the vehicle's wall time at
  // the position's time_boot_ms, from the latest SYSTEM_TIME, against the browser's
  // clock (same machine, or clocks in sync).
  function measureLag(pos, st) {
    if (!st.unix_us) return;
    const vehicleMs = st.unix_us / 1000 + (pos.time_boot_ms - st.boot_ms);
    const lag = Date.now() - vehicleMs;
    rover.lagMs.push(lag);
    if (rover.lagMs.length > 100) rover.lagMs.shift();
  }

  // -- the socket ---------------------------------------------------------------------

  let retryMs = 500;
  // The socket opens in the page's head (early.js), beside the libraries' loading and the
  // map's set-up: what comes before the page is drawn waits, the latest state only.
  let drawn = false;
  let pending = null; // the state to draw at the next frame
  let frameAsked = false;
  function drawPending() {
    frameAsked = false;
    const message = pending;
    pending = null;
    if (message) applyState(message);
  }
  function connect() {
    // The first time, the socket early.js opened in the page's head, if it has not failed.
    const early = window.roverEarlySocket;
    window.roverEarlySocket = null;
    let ws;
    if (early && early.ws.readyState <= WebSocket.OPEN) ws = early.ws;
    else {
      const scheme = location.protocol === "https:" ? "wss" : "ws";
      ws = new WebSocket(`${scheme}://${location.host}/ws`);
    }
    const opened = () => {
      rover.wsOpen = true;
      if (early && early.openedMs !== null && !("socket" in rover.marks)) rover.marks.socket = early.openedMs;
      mark("socket");
      retryMs = 500;
      document.body.dataset.server = "open";
      $("server-banner").classList.add("hidden");
    };
    ws.onopen = opened;
    ws.onmessage = onMessage;
    if (ws === (early && early.ws)) {
      if (ws.readyState === WebSocket.OPEN) opened();
      if (early.latest) onMessage(early.latest);
    }
    function onMessage(event) {
      let message;
      try {
        message = JSON.parse(event.data);
      } catch (error) {
        return;
      }
      if (message.type !== "state") return;
      rover.received += 1;
      // The latest state, with every log line since the last draw, is drawn at the
      // next animation frame: at most once a frame, and not at all while the page is
      // hidden (a background tab), which draws the latest when it is shown again.
      if (pending) {
        message.texts = pending.texts.concat(message.texts).slice(-300);
      }
      pending = message;
      if (drawn && !frameAsked) {
        frameAsked = true;
        requestAnimationFrame(drawPending);
      }
    }
    ws.onclose = () => {
      rover.wsOpen = false;
      document.body.dataset.server = "lost";
      $("server-banner").classList.remove("hidden");
      setTimeout(connect, retryMs);
      retryMs = Math.min(retryMs * 2, 5000);
    };
    ws.onerror = () => {};
  }

  // -- wiring -------------------------------------------------------------------------

  function showTab(name) {
    activeTab = name;
    for (const t of document.querySelectorAll(".tab")) t.classList.toggle("active", t.dataset.tab === name);
    for (const body of document.querySelectorAll(".tab-body")) body.classList.toggle("hidden", body.id !== `tab-${name}`);
    if (name === "params" && rover.params.size === 0) fetchParams();
    if (name === "logs" && !document.body.dataset.logs) listLogs();
    if (name === "plan") renderPlan();
    if (name === "status" && rover.state) drawStatus(rover.state);
  }

  async function start() {
    connect();
    // The station's config comes inlined in the page (no request before the map).
    try {
      rover.config = JSON.parse($("config").textContent);
      mark("config");
    } catch (error) {
      rover.config = { modes: [], tiles_url: null };
    }
    const sel = $("mode-select");
    for (const [number, name] of rover.config.modes || []) sel.append(el("option", { value: String(number), text: name }));
    initMap();
    for (const t of document.querySelectorAll(".tab")) t.addEventListener("click", () => showTab(t.dataset.tab));
    sel.addEventListener("change", () => command({ action: "mode", mode: Number(sel.value) }, `Mode ${sel.options[sel.selectedIndex].text}`));
    $("arm-btn").addEventListener("click", armOrDisarm);
    $("start-btn").addEventListener("click", async () => {
      if (await confirmBox("Start the mission (AUTO)?")) command({ action: "start" }, "Start mission");
    });
    $("goto-btn").addEventListener("click", () => setGotoMode(!gotoMode));
    $("hold-btn").addEventListener("click", () => command({ action: "hold" }, "HOLD"));
    $("rtl-btn").addEventListener("click", async () => {
      if (await confirmBox("Return to launch (RTL)?")) command({ action: "rtl" }, "RTL");
    });
    $("center-btn").addEventListener("click", () => {
      if (vehicleMarker) map.panTo(vehicleMarker.getLatLng());
    });
    $("trail-btn").addEventListener("click", () => trail.setLatLngs([]));
    $("upload-btn").addEventListener("click", uploadPlan);
    $("download-btn").addEventListener("click", downloadPlan);
    $("rtl-item-btn").addEventListener("click", () => {
      rover.edited[rover.plan] = true;
      rover.rows.push({ kind: "rtl" });
      renderPlan();
    });
    $("clear-btn").addEventListener("click", () => {
      rover.edited[rover.plan] = true;
      setRows(rover.plan, []);
      renderPlan();
      planStatus("Cleared (the vehicle keeps its mission until you upload).");
    });
    for (const b of document.querySelectorAll("#plan-kind .btn")) {
      b.addEventListener("click", () => {
        rover.plan = Number(b.dataset.plan);
        renderPlan();
        planStatus(["Tap the map to add waypoints.", "Tap the map to add fence vertices (one inclusion polygon).", "Tap the map to add rally points."][rover.plan]);
      });
    }
    $("open-file").addEventListener("change", (e) => {
      openFile(e.target.files[0]);
      e.target.value = "";
    });
    $("save-plan-btn").addEventListener("click", () => savePlan("plan"));
    $("save-wpl-btn").addEventListener("click", () => savePlan("waypoints"));
    $("param-search").addEventListener("input", renderParams);
    $("param-refresh").addEventListener("click", fetchParams);
    $("logs-refresh").addEventListener("click", listLogs);
    document.body.dataset.page = "loaded";
    drawn = true;
    drawPending(); // what came before the page was drawn, at once
  }

  document.addEventListener("DOMContentLoaded", start);
})();
