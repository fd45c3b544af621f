// A line chart: lines over a shared vertical range, the range's ends written at the left.

// `lines`: [{ colour, length, value: (k) => number }], each drawn across the canvas's width.
export function drawLineChart(canvas, lines) {
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  let lo = Infinity;
  let hi = -Infinity; // no spread: a long recording has more values than a call takes
  for (const { length, value } of lines) {
    for (let k = 0; k < length; k++) {
      lo = Math.min(lo, value(k));
      hi = Math.max(hi, value(k));
    }
  }
  if (!(hi >= lo)) return;
  for (const { colour, length, value } of lines) {
    ctx.strokeStyle = colour;
    ctx.beginPath();
    for (let k = 0; k < length; k++) {
      const x = (k / Math.max(1, length - 1)) * canvas.width;
      const y = canvas.height - 6 - ((value(k) - lo) / (hi - lo || 1)) * (canvas.height - 14);
      if (k === 0) ctx.moveTo(x, y);
      else ctx.lineTo(x, y);
    }
    ctx.stroke();
  }
  ctx.fillStyle = "#5c6475";
  ctx.font = "10px sans-serif";
  ctx.fillText(hi.toPrecision(3), 2, 10);
  ctx.fillText(lo.toPrecision(3), 2, canvas.height - 2);
}
