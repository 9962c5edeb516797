// studio's page script, run by the viser client (RunJavascriptMessage) in every tab.
// 1. Keys and on-screen correction buttons -> press/release messages on the API's /ws/browser
//    websocket, stamped with the browser's event time, so a held key corrects every step until
//    it is released. Arrow keys are swallowed here so that they never move viser's 3D camera.
// 2. Layout: the three frames (scene, input, prediction) shown large, side by side, in the
//    otherwise empty 3D area, drawn into canvases from the API's /ws/frames websocket (one
//    binary packet per step; far cheaper for the browser than viser images); below them the
//    counters line (from the same packets) and the live curves, copied from viser's uPlot
//    canvases in the panel.
(function () {
  if (window.__studio) return;
  const CONFIG = __STUDIO_CONFIG__;
  // the page's key: a secret of this server that only its page's address carries (?token=...); the
  // API's page doors (keys, frames, the study's answers) refuse whoever cannot present it
  const KEY = new URLSearchParams(location.search).get("token");
  const withKey = (url) => KEY ? `${url}${url.includes("?") ? "&" : "?"}token=${encodeURIComponent(KEY)}` : url;
  const studio = (window.__studio = { frames: {}, sent: [], connected: false, controls: { keys: {}, buttons: {} } });
  let tab = null;
  try {
    tab = sessionStorage.getItem("studioTab");
    if (!tab) sessionStorage.setItem("studioTab", (tab = "tab-" + Math.random().toString(36).slice(2, 10)));
  } catch (e) {
    tab = "tab-" + Math.random().toString(36).slice(2, 10);
  }
  studio.tab = tab;

  // -- the websocket to the API server --------------------------------------------------
  let socket = null;
  function connect() {
    socket = new WebSocket(withKey(`ws://${location.hostname}:${CONFIG.apiPort}/ws/browser?client=${encodeURIComponent(tab)}`));
    socket.onopen = () => { studio.connected = studio.everConnected = true; setBadge(); };
    socket.onmessage = (event) => {
      const message = JSON.parse(event.data);
      if (message.type === "controls") { studio.controls = message; releaseAll(); setBadge(); }
    };
    socket.onclose = (event) => {
      studio.connected = false; studio.refused = event.code === 1006 && !studio.everConnected; setBadge(); held.clear();
      setTimeout(connect, 1000);
    };
  }
  function send(message) {
    studio.sent.push({ ...message, at: performance.timeOrigin + performance.now() });  // when it left the page
    if (socket && socket.readyState === 1) socket.send(JSON.stringify(message));
  }
  const eventTime = (event) => performance.timeOrigin + event.timeStamp;

  // -- keys (capture phase, before viser's camera controls see them) ----------------------
  const held = new Map(); // control -> source
  function press(control, source, t) {
    if (held.has(control)) return;
    held.set(control, source);
    send({ type: "press", control, source, t });
  }
  function release(control, t) {
    if (!held.has(control)) return;
    held.delete(control);
    send({ type: "release", control, t });
  }
  function releaseAll() { for (const control of [...held.keys()]) release(control, Date.now()); }
  const typing = (target) => target && (target.tagName === "INPUT" || target.tagName === "TEXTAREA" || target.isContentEditable);
  window.addEventListener("keydown", (event) => {
    if (event.code === "Backspace" && studio.controls.method && !typing(event.target)) {  // undo the last 3 s
      event.preventDefault();
      event.stopImmediatePropagation();
      if (!event.repeat) send({ type: "undo", t: eventTime(event) });
      return;
    }
    if (!(event.code in studio.controls.keys) || typing(event.target)) return;
    event.preventDefault();
    event.stopImmediatePropagation();
    if (!event.repeat) press(event.code, "keyboard", eventTime(event));
  }, true);
  window.addEventListener("keyup", (event) => {
    if (!(event.code in studio.controls.keys) || typing(event.target)) return;
    event.preventDefault();
    event.stopImmediatePropagation();
    release(event.code, eventTime(event));
  }, true);
  window.addEventListener("blur", releaseAll);
  document.addEventListener("visibilitychange", () => { if (document.hidden) releaseAll(); });

  // -- on-screen correction buttons: held while the pointer is down ------------------------
  let pointerControl = null;
  document.addEventListener("pointerdown", (event) => {
    const button = event.target.closest && event.target.closest("button");
    if (!button) return;
    const control = studio.controls.buttons[button.textContent.trim()];
    if (!control) return;
    pointerControl = control;
    press(control, "button", eventTime(event));
  }, true);
  const pointerDone = (event) => {
    if (pointerControl === null) return;
    release(pointerControl, eventTime(event));
    pointerControl = null;
  };
  window.addEventListener("pointerup", pointerDone, true);
  window.addEventListener("pointercancel", pointerDone, true);

  // -- layout: large frames side by side ---------------------------------------------------
  const style = document.createElement("style");
  style.textContent = __STUDIO_CSS__;
  document.head.appendChild(style);
  const stage = document.createElement("div");
  stage.id = "studio-stage";
  const slots = {};
  for (const [label, slot] of Object.entries(CONFIG.images)) {
    const figure = document.createElement("figure");
    const canvas = document.createElement("canvas");
    canvas.id = "studio-" + slot;
    canvas.className = "studio-frame";
    canvas.setAttribute("role", "img");
    canvas.setAttribute("aria-label", label);
    canvas.width = canvas.height = 64;
    const caption = document.createElement("figcaption");
    caption.textContent = label;
    figure.append(canvas, caption);
    stage.appendChild(figure);
    slots[slot] = canvas;
    studio.frames[slot] = 0;
  }
  // the counters (steps, time taught, the learner's iterations and updates): plain text from the
  // frames' packets, cheap to redraw; viser's markdown cost the main thread 6-25 ms a time
  const statusLine = document.createElement("div");
  statusLine.id = "studio-status";
  stage.appendChild(statusLine);
  const badge = document.createElement("div");
  badge.id = "studio-badge";
  stage.appendChild(badge);
  function setBadge() {
    const keys = Object.keys(studio.controls.keys).map((k) => k.replace("Arrow", "")).join(" ");
    badge.textContent = studio.connected ? `keys ready (${studio.controls.method || ""}: ${keys})`
      : studio.refused ? "keys refused: open the address studio serve printed (it ends in ?token=...)" : "keys: connecting ...";
    badge.className = studio.connected ? "ok" : "waiting";
  }
  document.body.appendChild(stage);
  setBadge();
  // -- the first-time guide: what to press and what good looks like (dismissed once per browser) --
  if (CONFIG.guide) {
    const guide = document.createElement("div");
    guide.id = "studio-guide";
    const title = document.createElement("h3");
    title.textContent = CONFIG.guide.title;
    const list = document.createElement("ol");
    for (const step of CONFIG.guide.steps) {
      const item = document.createElement("li");
      item.textContent = step;
      list.appendChild(item);
    }
    const good = document.createElement("p");
    good.textContent = CONFIG.guide.good;
    const close = document.createElement("button");
    close.type = "button";
    close.textContent = "Got it";
    guide.append(title, list, good, close);
    stage.insertBefore(guide, stage.firstChild);
    let seen = false;
    try { seen = localStorage.getItem("studioGuideSeen") === "1"; } catch (e) { /* no storage: show it */ }
    guide.hidden = seen;
    close.addEventListener("click", () => {
      guide.hidden = true;
      try { localStorage.setItem("studioGuideSeen", "1"); } catch (e) { /* shown again next time */ }
    });
    const reopen = document.createElement("button");
    reopen.type = "button";
    reopen.id = "studio-guide-open";
    reopen.textContent = "How to teach";
    reopen.addEventListener("click", () => { guide.hidden = false; });
    stage.appendChild(reopen);
  }
  // -- the live frames: one binary packet per step from /ws/frames (studio.api.protocol) ------
  const decoding = {};  // slot -> a JPEG decode is running
  const waiting = {};  // slot -> the newest JPEG that came in meanwhile: drawn next, older ones are skipped
  function drawGray(canvas, bytes, width, height) {
    if (canvas.width !== width || canvas.height !== height) { canvas.width = width; canvas.height = height; }
    const context = canvas.getContext("2d");
    const image = context.createImageData(width, height);
    const rgba = image.data;
    for (let i = 0, j = 0; i < bytes.length; i += 1, j += 4) {
      rgba[j] = rgba[j + 1] = rgba[j + 2] = bytes[i];
      rgba[j + 3] = 255;
    }
    context.putImageData(image, 0, 0);
  }
  async function drawJpeg(canvas, bytes, width, height) {
    const bitmap = await createImageBitmap(new Blob([bytes], { type: "image/jpeg" }));
    if (canvas.width !== width || canvas.height !== height) { canvas.width = width; canvas.height = height; }
    canvas.getContext("2d").drawImage(bitmap, 0, 0);
    bitmap.close();
  }
  function decodeJpeg(slot, canvas, bytes, width, height) {
    if (decoding[slot]) {
      waiting[slot] = [canvas, bytes, width, height];
      return;
    }
    decoding[slot] = true;
    drawJpeg(canvas, bytes, width, height)
      .then(() => { studio.frames[slot] += 1; })
      .catch(() => { /* a frame that does not decode: the next one will */ })
      .finally(() => {
        decoding[slot] = false;
        const next = waiting[slot];
        delete waiting[slot];
        if (next) decodeJpeg(slot, ...next);
      });
  }
  function showFrames(buffer) {
    const length = new DataView(buffer).getUint32(0);
    const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, length)));
    let at = 4 + length;
    for (const part of header.parts) {
      const bytes = new Uint8Array(buffer, at, part.bytes);
      at += part.bytes;
      const canvas = slots[part.slot];
      if (!canvas) continue;
      if (part.format === "gray") {
        drawGray(canvas, bytes, part.width, part.height);
        studio.frames[part.slot] += 1;
      } else {
        decodeJpeg(part.slot, canvas, bytes, part.width, part.height);
      }
    }
    studio.step = header.step;
    if (header.status !== undefined && header.status !== statusLine.textContent) statusLine.textContent = header.status;
  }
  function connectFrames() {
    const frames = new WebSocket(withKey(`ws://${location.hostname}:${CONFIG.apiPort}/ws/frames`));
    frames.binaryType = "arraybuffer";
    frames.onmessage = (event) => { if (event.data instanceof ArrayBuffer) showFrames(event.data); };
    frames.onclose = (event) => { if (event.code !== 1003) setTimeout(connectFrames, 1000); };
  }
  // the curves: viser's uPlot canvases (in the panel) copied twice a second into the stage
  const curves = document.createElement("div");
  curves.id = "studio-curves";
  stage.appendChild(curves);
  const curveSlots = {};
  for (const [title, legend] of Object.entries(CONFIG.curves || {})) {
    const figure = document.createElement("figure");
    const canvas = document.createElement("canvas");
    canvas.setAttribute("aria-label", title);
    const caption = document.createElement("figcaption");
    caption.textContent = legend ? `${title} (${legend})` : title;
    figure.append(canvas, caption);
    curves.appendChild(figure);
    curveSlots[title] = canvas;
  }
  studio.curves = 0;
  function mirrorCurves() {
    for (const plot of document.querySelectorAll(".uplot")) {
      const title = plot.querySelector(".u-title");
      const target = title && curveSlots[title.textContent];
      const source = plot.querySelector("canvas");
      if (!target || !source || !source.width || !source.height) continue;
      if (target.width !== source.width || target.height !== source.height) {
        target.width = source.width;
        target.height = source.height;
      }
      const context = target.getContext("2d");
      context.clearRect(0, 0, target.width, target.height);
      context.drawImage(source, 0, 0);
      studio.curves += 1;
    }
  }
  setInterval(mirrorCurves, 500);
  connect();
  connectFrames();

  // -- a user study: the protocol's steps over the studio (studio serve --study) -------------
  if (!CONFIG.study) return;
  const NAMES = CONFIG.methods || {};  // method -> its way of teaching and name (studio/core/methods.py)
  const api = (path) => withKey(`http://${location.hostname}:${CONFIG.apiPort}${path}`);
  const overlay = document.createElement("div");
  overlay.id = "studio-study";
  const card = document.createElement("div");
  card.className = "card";
  overlay.appendChild(card);
  const countdown = document.createElement("div");
  countdown.id = "studio-countdown";
  countdown.hidden = true;
  document.body.append(overlay, countdown);
  let shown = null;
  const el = (tag, props = {}, ...children) => {
    const node = Object.assign(document.createElement(tag), props);
    node.append(...children);
    return node;
  };
  const clock = (seconds) => `${Math.floor(seconds / 60)}:${String(Math.floor(seconds % 60)).padStart(2, "0")}`;
  function render(state) {
    studio.study = state;
    const teaching = state.kind === "practice" || state.kind === "teach";
    overlay.hidden = teaching;
    countdown.hidden = !teaching;
    if (teaching) {
      const what = state.kind === "practice" ? "Practice" : `Teaching ${state.position} of ${state.conditions}`;
      countdown.textContent = `${what}: ${NAMES[state.method] || state.method} \u00b7 ${clock(state.remaining_s)} left` +
        (state.running ? "" : " (paused)");
      shown = state.phase;
      return;
    }
    if (state.phase === shown) return;
    shown = state.phase;
    card.replaceChildren();
    const error = el("p", { className: "error" });
    const answer = async (payload) => {
      error.textContent = "";
      try {
        const response = await fetch(api("/api/study/answer"), {
          method: "POST", headers: { "Content-Type": "text/plain" }, body: JSON.stringify({ phase: state.phase, answer: payload }) });
        const reply = await response.json();
        if (!response.ok) { error.textContent = reply.detail || "that did not work"; return; }
        shown = null;
        render(reply);
      } catch (e) { error.textContent = "the studio is not answering; try again in a moment"; }
    };
    const go = (label, collect) => el("button", { type: "button", className: "go", textContent: label, onclick: () => answer(collect()) });
    if (state.kind === "consent") {
      card.append(el("h2", { textContent: "Before we start" }), el("p", { textContent: state.text }),
        el("p", { className: "small", textContent: `Consent version ${state.version}` }), go("I agree", () => ({ agree: true })));
    } else if (state.kind === "form") {
      const inputs = {};
      card.append(el("h2", { textContent: "About you" }));
      for (const field of state.fields) {
        let input;
        if (field.type === "choice") {
          input = el("select", { name: field.id }, el("option", { value: "", textContent: "choose ..." }),
            ...field.options.map((option) => el("option", { value: option, textContent: option })));
        } else {
          input = el("input", { name: field.id, type: "text", maxLength: 1000 });
        }
        inputs[field.id] = input;
        card.append(el("label", {}, el("span", { textContent: field.label }), input));
      }
      card.append(go("Continue", () => Object.fromEntries(Object.entries(inputs).map(([k, v]) => [k, v.value]))));
    } else if (state.kind === "instructions") {
      const practice = state.practice_s > 0 ? `You will practise for ${clock(state.practice_s)}, then teach for ${clock(state.time_limit_s)}.`
        : `You will teach for ${clock(state.time_limit_s)}.`;
      card.append(el("h2", { textContent: `Way of teaching ${state.position} of ${state.conditions}: ${NAMES[state.method] || state.method}` }));
      const text = el("p");
      const escaped = state.text.replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
      text.innerHTML = escaped.replace(/\*\*(.+?)\*\*/g, "<b>$1</b>");
      card.append(text, el("p", { textContent: practice }), go(state.practice_s > 0 ? "Start practice" : "Start", () => ({})));
    } else if (state.kind === "tlx") {
      // Each slider starts unset (no thumb, no number): one left where it started is no answer, so
      // Continue waits until every slider has been moved (as jsPsych's require_movement), and the
      // answer says which scales were moved.
      const sliders = {};
      const moved = new Set();
      const left = el("p", { className: "small", id: "studio-tlx-left" });
      card.append(el("h2", { textContent: `How was teaching by ${NAMES[state.method] || state.method}?` }),
        el("p", { className: "small", textContent: "Move each slider (0-100) to your answer." }));
      const next = go("Continue", () => ({
        ...Object.fromEntries(Object.entries(sliders).map(([k, v]) => [k, Number(v.value)])), moved: [...moved] }));
      const update = () => {
        const missing = state.scales.length - moved.size;
        next.disabled = missing > 0;
        left.textContent = missing > 0 ? `${missing} of ${state.scales.length} still to move.` : "";
      };
      for (const scale of state.scales) {
        const value = el("output", { textContent: "\u2013" });
        const slider = el("input", { type: "range", min: 0, max: 100, step: 5, value: 50, name: scale.id, className: "unset" });
        slider.setAttribute("aria-valuetext", "not answered");
        const touch = () => {
          moved.add(scale.id);
          slider.classList.remove("unset");
          slider.removeAttribute("aria-valuetext");
          value.textContent = slider.value;
          update();
        };
        for (const type of ["input", "change", "pointerdown"]) slider.addEventListener(type, touch);
        sliders[scale.id] = slider;
        card.append(el("label", { className: "scale" }, el("span", { textContent: scale.label }),
          el("div", { className: "range" }, el("small", { textContent: scale.low }), slider, el("small", { textContent: scale.high }), value)));
      }
      update();
      card.append(left, next);
    } else if (state.kind === "preference") {
      card.append(el("h2", { textContent: "Which way of teaching did you prefer?" }));
      const choices = state.choices.map((method, i) => el("label", { className: "choice" },
        el("input", { type: "radio", name: "preference", value: method }), `${i === 0 ? "The first" : "The second"}: ${NAMES[method] || method}`));
      const reason = el("textarea", { name: "reason", rows: 3, maxLength: 1000, placeholder: "Why? (a sentence is enough)" });
      card.append(...choices, reason, go("Finish", () => {
        const picked = card.querySelector("input[name=preference]:checked");
        return { choice: picked ? picked.value : null, reason: reason.value };
      }));
    } else if (state.kind === "done") {
      card.append(el("h2", { textContent: "Thank you!" }), el("p", { textContent: "You have finished the study. You may close this page." }));
    }
    if (state.error) error.textContent = state.error;
    card.append(error);
  }
  async function poll() {
    try {
      const response = await fetch(api("/api/study"));
      if (response.ok) render(await response.json());
    } catch (e) { /* the server restarts: the next poll finds it */ }
    setTimeout(poll, 400);
  }
  poll();
})();
