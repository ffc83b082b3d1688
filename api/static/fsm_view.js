// The job state machine, drawn from the mermaid text that `transitions` writes for it
// (GET /fsm). The page parses the text's states, transitions and active class and lays the
// states out on a fixed grid, so no diagram library has to be shipped: the pipeline's
// stages in a row, the states a job leaves the row for below it. Edges out of the current
// state are drawn dark and labelled with their triggers.

const SVG = "http://www.w3.org/2000/svg";
const W = 900;
const ROW = [70, 190];
const GRID = {
  QUEUED: [60, 0], ISOLATE: [170, 0], GRASP: [280, 0], CLASSIFY: [390, 0], UNFOLD: [500, 0],
  SPREAD: [610, 0], FOLD: [720, 0], DONE: [840, 0],
  PAUSED: [280, 1], FAILED: [610, 1], CANCELLED: [840, 1],
};
const NODE_W = 92;
const NODE_H = 30;

export function parseMermaid(text) {
  const states = [];
  const edges = [];
  let current = null;
  for (const line of text.split("\n")) {
    let m = line.match(/^\s*state "([^"]*)" as (\w+)/);
    if (m) { states.push({ id: m[2], name: m[1] }); continue; }
    m = line.match(/^\s*Class (\w+) s_active/);
    if (m) { current = m[1]; continue; }
    m = line.match(/^\s*(\w+) --> (\w+)(?::\s*(.*))?$/);
    if (m) edges.push({ from: m[1], to: m[2], label: (m[3] ?? "").replace(/ \[internal\]/g, "") });
  }
  return { states, edges, current };
}

function el(tag, attrs, text) {
  const node = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (text !== undefined) node.textContent = text;
  return node;
}

function position(id, extras) {
  if (GRID[id]) return { x: GRID[id][0], y: ROW[GRID[id][1]] };
  const i = extras.indexOf(id);
  return { x: 60 + 110 * i, y: ROW[1] + 80 };
}

function path(a, b, from, to) {
  if (from === to) {  // a self-loop above the node
    return { d: `M ${a.x - 12} ${a.y - NODE_H / 2} C ${a.x - 30} ${a.y - 55}, ` +
                `${a.x + 30} ${a.y - 55}, ${a.x + 12} ${a.y - NODE_H / 2}`,
             mid: { x: a.x, y: a.y - 50 } };
  }
  if (a.y === b.y) {  // along a row: arc above (forward) or below (backward) it
    const span = Math.abs(b.x - a.x);
    const up = b.x > a.x ? -1 : 1;
    const bend = span <= 120 ? 0 : up * Math.min(55, 12 + span / 14);
    const y0 = a.y + (bend ? up * NODE_H / 2 : 0);
    const x0 = a.x + (bend ? 0 : Math.sign(b.x - a.x) * NODE_W / 2);
    const x1 = b.x - (bend ? 0 : Math.sign(b.x - a.x) * NODE_W / 2);
    const y1 = b.y + (bend ? up * NODE_H / 2 : 0);
    const cy = a.y + bend * 2;
    return { d: `M ${x0} ${y0} Q ${(x0 + x1) / 2} ${cy}, ${x1} ${y1}`,
             mid: { x: (x0 + x1) / 2, y: (y0 + cy) / 2 } };
  }
  const down = b.y > a.y ? 1 : -1;
  const x0 = a.x + (b.x - a.x) * 0.08;
  const x1 = b.x - (b.x - a.x) * 0.08;
  const y0 = a.y + down * NODE_H / 2;
  const y1 = b.y - down * NODE_H / 2;
  // Labels sit near the far end: the edges out of one state fan out, so they part there.
  return { d: `M ${x0} ${y0} L ${x1} ${y1}`,
           mid: { x: x0 + 0.72 * (x1 - x0), y: y0 + 0.72 * (y1 - y0) } };
}

export function drawFsm(text) {
  const { states, edges, current } = parseMermaid(text);
  const extras = states.map((s) => s.id).filter((id) => !GRID[id]);
  const height = extras.length ? ROW[1] + 130 : ROW[1] + 50;
  const svg = el("svg", { viewBox: `0 0 ${W} ${height}`, role: "img",
                          "aria-labelledby": "fsm-title" });
  svg.append(el("title", { id: "fsm-title" },
    `Job state machine: ${states.length} states, ${edges.length} transitions` +
    (current ? `; the job is in ${current.toLowerCase()}` : "")));
  const defs = el("defs", {});
  for (const [id, colour] of [["arrow", "#9aa0a6"], ["arrow-dark", "#111"]]) {
    const marker = el("marker", { id, viewBox: "0 0 10 10", refX: 9, refY: 5,
                                  markerWidth: 6, markerHeight: 6, orient: "auto-start-reverse" });
    marker.append(el("path", { d: "M 0 0 L 10 5 L 0 10 z", fill: colour }));
    defs.append(marker);
  }
  svg.append(defs);
  const labels = [];
  // The edges out of the current state go last, so they are drawn over the others.
  const ordered = [...edges].sort((a, b) => (a.from === current) - (b.from === current));
  for (const e of ordered) {
    const a = position(e.from, extras);
    const b = position(e.to, extras);
    const { d, mid } = path(a, b, e.from, e.to);
    const dark = e.from === current;
    svg.append(el("path", { d, class: dark ? "edge from-current" : "edge",
                            "marker-end": `url(#${dark ? "arrow-dark" : "arrow"})` }));
    if (dark && e.label) labels.push(el("text", { x: mid.x, y: mid.y - 3, class: "label",
                                                  "text-anchor": "middle" }, e.label));
  }
  for (const s of states) {
    const p = position(s.id, extras);
    const g = el("g", { class: s.id === current ? "node current" : "node",
                        "data-state": s.id.toLowerCase() });
    g.append(el("rect", { x: p.x - NODE_W / 2, y: p.y - NODE_H / 2, width: NODE_W,
                          height: NODE_H }));
    g.append(el("text", { x: p.x, y: p.y }, s.name.toLowerCase()));
    svg.append(g);
  }
  svg.append(...labels);
  return svg;
}
