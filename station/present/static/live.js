// The live page: the camera image fetched afresh as soon as the last one is drawn, and the
// state polled four times a second. (Not the MJPEG stream: a browser keeps six connections to
// one server, and a stream holds one for good in every tab.) Each run's row records when it
// first appeared (data-seen, ms) beside when the station reported it (data-reported), so the
// delay can be read off the page. When the session ends the page keeps what it showed last (the
// image, the runs, the status): a frame is put on screen only once it has arrived whole, and
// nothing is cleared when the station stops answering.
const token = document.body.dataset.token;
const q = token ? "?token=" + encodeURIComponent(token) : "";
const view = document.getElementById("view");
let asked = 0;
let ended = false;         // the station said the session ended: nothing more to fetch
let onScreen = null;       // the object URL of the frame shown
const drawn = {frames: 0, width: 0};   // what this page has shown (the tests read it)
view.onload = () => {
  drawn.frames += 1;
  drawn.width = view.naturalWidth;
  setTimeout(nextFrame, 50);
};
view.onerror = () => setTimeout(nextFrame, 500);
async function nextFrame() {
  if (ended) return;
  asked += 1;
  try {
    const r = await fetch("frame.jpg?n=" + asked + (token ? "&token=" + encodeURIComponent(token) : ""),
                          {cache: "no-store"});
    if (!r.ok) throw new Error("no frame yet");
    const url = URL.createObjectURL(await r.blob());
    const old = onScreen;
    onScreen = url;
    view.src = url;
    if (old) URL.revokeObjectURL(old);
  } catch (e) {
    setTimeout(nextFrame, 500);   // no frame yet, the station is busy, or it has gone
  }
}
nextFrame();
const shown = new Map();   // "video#run" -> reported time of the row on the page

function row(r) {
  const tr = document.createElement("tr");
  tr.dataset.key = r.video + "#" + r.run;
  tr.dataset.reported = r.reported_unix_ms;
  tr.dataset.seen = Date.now();
  const cells = [[r.video, "l path"], [r.run, ""], [r.kind, "l"],
                 [r.t_start_s.toFixed(1) + "-" + r.t_stop_s.toFixed(1), ""], [r.x_e_mm.toFixed(2), ""],
                 [r.y_e_mm.toFixed(2), ""], [r.dtheta_deg.toFixed(3), ""], [r.sigma_mm.toFixed(2), ""]];
  for (const [text, cls] of cells) {
    const td = document.createElement("td");
    td.textContent = text;
    if (cls) td.className = cls;
    tr.appendChild(td);
  }
  return tr;
}

function status(s) {
  const mb = (s.recording_bytes / 1e6).toFixed(1);
  return `${s.state} | t ${s.t_s.toFixed(1)} s | ${s.fps.toFixed(1)} frames/s | ${s.frames} frames, ` +
    `${s.lost_frames} without the marker | ${s.frames_dropped} dropped | recording ${mb} MB | ` +
    `${s.reconnects} reconnects` + (s.finished ? " | session ended" : "");
}

let last = null;   // the last state the station sent
async function poll() {
  try {
    const s = await (await fetch("state.json" + q, {cache: "no-store"})).json();
    last = s;
    ended = ended || s.finished;
    document.getElementById("status").textContent = status(s);
    const body = document.querySelector("#runs tbody");
    const now = new Set();
    for (const r of s.runs) {
      const key = r.video + "#" + r.run;
      now.add(key);
      if (shown.get(key) === r.reported_unix_ms) continue;
      const old = [...body.rows].find(tr => tr.dataset.key === key);
      if (old) old.replaceWith(row(r)); else body.appendChild(row(r));
      shown.set(key, r.reported_unix_ms);
    }
    for (const tr of [...body.rows]) {   // the final segmentation may merge or drop a run
      if (!now.has(tr.dataset.key)) { tr.remove(); shown.delete(tr.dataset.key); }
    }
    const notes = document.getElementById("notes");
    notes.replaceChildren(...s.notes.map(n => {
      const p = document.createElement("p");
      p.className = "warn";
      p.textContent = n;
      return p;
    }));
  } catch (e) {
    if (ended) return;   // the final state is on the page: it stays
    document.getElementById("status").textContent = (last ? status(last) + " | " : "") +
      "the station is not answering (the session may have ended)";
  }
  if (!ended) setTimeout(poll, 250);
}
poll();
