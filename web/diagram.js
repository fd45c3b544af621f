// The circuit diagram, drawn where the simulation's own gate layout puts every gate.

const svgNS = "http://www.w3.org/2000/svg";
function svg(tag, attrs, text) {
  const el = document.createElementNS(svgNS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  if (text !== undefined) el.textContent = text;
  return el;
}

// Draws the gates where the simulation's own layout puts them; returns a function that writes
// the current angle values under the gates.
export function drawDiagram(container, layout, qubits) {
  const rowHeight = 44;
  const left = 34;
  const top = 18;
  // A column of rotations is as wide as a gate's box; one that holds only CZs, as its dots.
  const columns = Math.max(...layout.map((g) => g.column)) + 1;
  const widths = Array.from({ length: columns }, (_, c) => (layout.some((g) => g.column === c && g.gate !== "cz") ? 42 : 16));
  const starts = widths.map((_, c) => left + widths.slice(0, c).reduce((a, b) => a + b, 0));
  const width = left + widths.reduce((a, b) => a + b, 0) + 30;
  const height = top + qubits * rowHeight;
  const root = svg("svg", { width, height, viewBox: `0 0 ${width} ${height}`, role: "img" });
  const y = (q) => top + q * rowHeight + 12;
  const x = (c) => starts[c] + widths[c] / 2;
  for (let q = 0; q < qubits; q++) {
    root.append(svg("line", { class: "wire", x1: left - 6, y1: y(q), x2: width - 8, y2: y(q) }));
    root.append(svg("text", { class: "label", x: 14, y: y(q) }, `q${q}`));
    root.append(svg("text", { class: "label", x: width - 16, y: y(q) - 11 }, "Z"));
  }
  const valueLabels = [];
  for (const g of layout) {
    if (g.gate === "cz") {
      root.append(svg("line", { class: "cz", x1: x(g.column), y1: y(g.control), x2: x(g.column), y2: y(g.target) }));
      for (const q of [g.control, g.target]) root.append(svg("circle", { class: "dot", cx: x(g.column), cy: y(q), r: 4 }));
      continue;
    }
    const isInput = g.angle.source === "input";
    root.append(
      svg("rect", { class: isInput ? "box input" : "box", x: x(g.column) - 18, y: y(g.qubit) - 11, width: 36, height: 22, rx: 3 }),
    );
    const name = isInput ? `x${g.angle.index}` : `θ${g.angle.index}`;
    root.append(svg("text", { class: "label", x: x(g.column), y: y(g.qubit) }, `R${g.axis.toLowerCase()}`));
    const value = svg("text", { class: "value", x: x(g.column), y: y(g.qubit) + 21, "data-angle": name }, name);
    valueLabels.push({ el: value, angle: g.angle });
    root.append(value);
  }
  container.replaceChildren(root);
  // A label is written only when its text changes, since every write makes the browser lay the
  // diagram out again; an angle not given keeps its name.
  return (theta, inputs) => {
    for (const label of valueLabels) {
      const { angle } = label;
      const v = angle.source === "input" ? inputs[angle.index] : theta[angle.index];
      const text = v === undefined ? (angle.source === "input" ? `x${angle.index}` : `θ${angle.index}`) : v.toFixed(2);
      if (text !== label.text) label.el.textContent = label.text = text;
    }
  };
}
