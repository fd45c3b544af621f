"""Extracts the published learning curves of the paper's classical Mnih reference (its figure
`classical-mnih`, pgfplots data in the paper's LaTeX source) into CSVs for
`train plot --reference`.

    python3 results/paper/extract.py path/to/hybrid-qrl-atari.tex results/paper

The figure is matplotlib output (tikzplotlib): each curve is an `\\addplot table` of the mean
over the paper's runs, preceded by a `\\path ... --cycle` of its shaded band, which
fill_between writes as (x0, upper0), the lower edge forward, (xN, upperN), the upper edge
backward. sd is half the band's width; the script checks the mean sits in the band's middle.
"""
import re
import sys

tex, out = sys.argv[1], sys.argv[2]
lines = open(tex).read().split("\n")
start = next(i for i, l in enumerate(lines) if l.startswith("%% file: graphics/figures/classical-mnih.tex"))
end = next(i for i, l in enumerate(lines) if i > start and l.startswith("%% file:"))

tables = [i for i in range(start, end) if lines[i].startswith("\\addplot [semithick") and lines[i + 1].startswith("table")]
assert len(tables) == 2, "expected the Pong and the Breakout curve"
for game, table in zip(["pong", "breakout"], tables):
    mean = []
    i = table + 2
    while not lines[i].startswith("};"):
        step, value = lines[i].split()
        mean.append((float(step), float(value)))
        i += 1
    cycle = max(k for k in range(start, table) if lines[k].strip() == "--cycle;")
    path = max(k for k in range(start, cycle) if lines[k].startswith("\\path"))
    band = [(float(a), float(b)) for a, b in re.findall(r"axis cs:([-\d.e]+),([-\d.e]+)", "\n".join(lines[path:cycle]))]
    n = len(mean)
    assert len(band) == 2 * n + 2, (game, len(band), n)
    lower, upper = band[1 : 1 + n], band[2 + n : 2 + 2 * n][::-1]
    assert [s for s, _ in lower] == [s for s, _ in mean] == [s for s, _ in upper], game
    with open(f"{out}/{game}-mnih.csv", "w") as f:
        f.write("env_step,mean,sd\n")
        for (step, m), (_, lo), (_, up) in zip(mean, lower, upper):
            assert abs((up + lo) / 2 - m) < 1e-6 * max(1.0, abs(m)), (game, step)
            f.write(f"{int(step)},{m:.4f},{(up - lo) / 2:.4f}\n")
    print(f"{out}/{game}-mnih.csv: {n} points, {int(mean[0][0])} to {int(mean[-1][0])} steps")

# The latent feature distributions (appendix H, figure `feature-distributions`): a matplotlib
# boxplot per panel (hybrid, then classical). tikzplotlib writes, per panel, the 16 boxes as
# `\path` rectangles (x +- 0.4, from q1 to q3), then per feature its two whiskers (from q1 down,
# from q3 up), two caps and, where there are any, its outliers (diamond marks), and last the 16
# median lines.
start = next(i for i, l in enumerate(lines) if l.startswith("%% file: graphics/figures/feature-distributions.tex"))
end = next((i for i, l in enumerate(lines) if i > start and l.startswith("%% file:")), len(lines))
panels = [i for i in range(start, end) if lines[i].startswith("\\nextgroupplot")] + [end]
number = r"([-\d.e]+)"


def tables(first, last):
    """Each `\\addplot` of lines[first:last]: (is_marks, [(x, y), ...])."""
    out = []
    for i in range(first, last):
        if lines[i].startswith("\\addplot"):
            rows, k = [], i + 2
            while not lines[k].startswith("};"):
                x, y = lines[k].split()
                rows.append((float(x), float(y)))
                k += 1
            out.append(("only marks" in lines[i], rows))
    return out


for model, first, last in zip(["hybrid", "classical"], panels, panels[1:]):
    text = "\n".join(lines[first:last])
    boxes = []
    for path in re.findall(r"\\path \[draw=darkslategray66[^\]]*\]\n(.*?)--cycle;", text, re.S):
        corners = [(float(a), float(b)) for a, b in re.findall(r"axis cs:" + number + "," + number, path)]
        xs, ys = [c[0] for c in corners], [c[1] for c in corners]
        boxes.append({"x": round((min(xs) + max(xs)) / 2), "q1": min(ys), "q3": max(ys)})
    assert len(boxes) == 16, (model, len(boxes))
    lines_only = [rows for marks, rows in tables(first, last) if not marks]
    whiskers, medians = lines_only[: 4 * 16], lines_only[4 * 16 :]
    assert len(medians) == 16, (model, len(medians))
    for k, b in enumerate(boxes):
        low, high, cap_low, cap_high = whiskers[4 * k : 4 * k + 4]
        assert low[0] == (b["x"], b["q1"]) and high[0] == (b["x"], b["q3"]), (model, k)
        assert cap_low[0][1] == low[1][1] and cap_high[0][1] == high[1][1], (model, k)
        b["whisker_low"], b["whisker_high"] = low[1][1], high[1][1]
        (x0, m0), (x1, m1) = medians[k]
        assert abs((x0 + x1) / 2 - b["x"]) < 1e-9 and m0 == m1 and b["q1"] <= m0 <= b["q3"], (model, k)
        b["median"] = m0
    with open(f"{out}/latent-{model}.csv", "w") as f:
        f.write("feature,q1,median,q3,whisker_low,whisker_high\n")
        for b in boxes:
            f.write(f"{b['x']},{b['q1']:.6f},{b['median']:.6f},{b['q3']:.6f},{b['whisker_low']:.6f},{b['whisker_high']:.6f}\n")
    print(f"{out}/latent-{model}.csv: 16 boxes, whiskers from {min(b['whisker_low'] for b in boxes):.2f} to {max(b['whisker_high'] for b in boxes):.2f}")
