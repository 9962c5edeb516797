// studio's page script, run by the viser client (RunJavascriptMessage) in every tab.
// 1. Keys and on-screen correction buttons -> press/release messages on the API's /ws/browser
//    websocket, stamped with the browser's event time, so a held key corrects every step until
//    it is released. Arrow keys are swallowed here so that they never move viser's 3D camera.
// 2. Layout: the three frames (scene, input, prediction) shown large, side by side, in the
//    otherwise empty 3D area, mirrored from viser's own image elements; below them the live
//    curves, copied from viser's uPlot canvases in the panel.
(function () {
  if (window.__studio) return;
  const CONFIG = __STUDIO_CONFIG__;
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
    const token = CONFIG.apiToken ? `&token=${encodeURIComponent(CONFIG.apiToken)}` : "";
    socket = new WebSocket(`ws://${location.hostname}:${CONFIG.apiPort}/ws/browser?client=${encodeURIComponent(tab)}${token}`);
    socket.onopen = () => { studio.connected = true; setBadge(); };
    socket.onmessage = (event) => {
      const message = JSON.parse(event.data);
      if (message.type === "controls") { studio.controls = message; releaseAll(); setBadge(); }
    };
    socket.onclose = () => { studio.connected = false; setBadge(); held.clear(); setTimeout(connect, 1000); };
  }
  function send(message) {
    studio.sent.push(message);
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
    const img = document.createElement("img");
    img.id = "studio-" + slot;
    img.alt = label;
    const caption = document.createElement("figcaption");
    caption.textContent = label;
    figure.append(img, caption);
    stage.appendChild(figure);
    slots[label] = img;
    studio.frames[slot] = 0;
  }
  const badge = document.createElement("div");
  badge.id = "studio-badge";
  stage.appendChild(badge);
  function setBadge() {
    const keys = Object.keys(studio.controls.keys).map((k) => k.replace("Arrow", "")).join(" ");
    badge.textContent = studio.connected ? `keys ready (${studio.controls.method || ""}: ${keys})` : "keys: connecting ...";
    badge.className = studio.connected ? "ok" : "waiting";
  }
  document.body.appendChild(stage);
  setBadge();
  function mirror() {
    for (const img of document.querySelectorAll("img")) {
      if (img.closest("#studio-stage")) continue;
      const box = img.parentElement && img.parentElement.parentElement;
      const label = box && box.firstElementChild && box.firstElementChild.textContent;
      const target = label && slots[label];
      if (!target) continue;
      box.classList.add("studio-mirrored");
      if (target.src !== img.src) {
        target.src = img.src;
        studio.frames[CONFIG.images[label]] += 1;
      }
    }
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
  new MutationObserver(mirror).observe(document.body, { subtree: true, childList: true, attributes: true, attributeFilter: ["src"] });
  connect();
})();
