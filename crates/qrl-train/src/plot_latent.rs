//! `train plot --latent`: the paper's appendix H figure. For each run, one box per latent
//! feature over the values `latent.csv` sampled during training (every `latent_every` steps),
//! with ±π marked: the hybrid model's features stay within about ±π, the classical bottleneck's
//! do not. Boxes are drawn as matplotlib draws them (the paper's figure was made with it; see
//! [`BoxStats`]).

use crate::csv_file::CsvFile;
use crate::plot::save_png;
use anyhow::{bail, Result};
use plotters::prelude::*;
use qrl_core::stats::BoxStats;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// A run's latent features: the setting's name and, per feature, every sampled value.
struct Samples {
    setting: String,
    /// The first and last step sampled.
    steps: (u64, u64),
    features: Vec<Vec<f64>>,
}

fn read_samples(dir: &Path) -> Result<Samples> {
    let config = crate::config::TrainConfig::read_run(dir)?;
    let path = dir.join("latent.csv");
    if !path.exists() {
        bail!(
            "{} has no latent.csv: a mnih model has no latent features, and a run writes the first row at step latent_every",
            dir.display()
        );
    }
    let table = CsvFile::read(&path)?;
    if table.header.first().map(String::as_str) != Some("env_step") || table.header.len() < 2 {
        bail!("{}: the first line must be env_step,latent_0,latent_1,…, found {:?}", path.display(), table.header.join(","));
    }
    let mut features = vec![Vec::new(); table.header.len() - 1];
    let mut steps: Option<(u64, u64)> = None;
    for (_, cells) in table.finite_rows(&format!("{} finite numbers", table.header.len()))? {
        let step = cells[0] as u64;
        steps = Some((steps.map_or(step, |(first, _)| first), step));
        features.iter_mut().zip(&cells[1..]).for_each(|(f, &v)| f.push(v));
    }
    let Some(steps) = steps else {
        bail!("{}: no samples yet (one is written every {} steps)", path.display(), config.latent_every);
    };
    Ok(Samples { setting: format!("{} {} ({})", config.game, config.preset, config.model.name()), steps, features })
}

// The colours of the paper's figure, feature after feature.
const COLOURS: [RGBColor; 4] = [RGBColor(46, 125, 174), RGBColor(107, 84, 138), RGBColor(234, 109, 113), RGBColor(128, 128, 128)];

/// Published boxes (as `results/paper/latent-hybrid.csv`, read from the paper's tex): a CSV of
/// `feature,q1,median,q3,whisker_low,whisker_high`, one row per feature in order.
pub fn read_reference(path: &Path) -> Result<Vec<BoxStats>> {
    const HEADER: [&str; 6] = ["feature", "q1", "median", "q3", "whisker_low", "whisker_high"];
    let table = CsvFile::read(path)?;
    if table.header != HEADER {
        bail!("{}: the first line of a box reference must be `{}`, found {:?}", path.display(), HEADER.join(","), table.header.join(","));
    }
    let mut boxes = Vec::new();
    for row in &table.rows {
        let cells: Option<Vec<f64>> = row.cells.iter().map(|v| v.parse::<f64>().ok().filter(|v| v.is_finite())).collect();
        match cells.as_deref() {
            Some(&[feature, q1, median, q3, whisker_low, whisker_high])
                if feature == boxes.len() as f64 && whisker_low <= q1 && q1 <= median && median <= q3 && q3 <= whisker_high =>
            {
                boxes.push(BoxStats { q1, median, q3, whisker_low, whisker_high, outliers: Vec::new() })
            }
            _ => bail!(
                "{} line {}: expected feature {} and five ordered numbers (whisker_low <= q1 <= median <= q3 <= whisker_high), found {:?}",
                path.display(),
                row.line,
                boxes.len(),
                row.text()
            ),
        }
    }
    if boxes.is_empty() {
        bail!("{}: no boxes", path.display());
    }
    Ok(boxes)
}

/// Draws `b` at `x`, `half` wide each side: whiskers with caps, the box, the median, the outliers.
fn draw_box<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>,
    b: &BoxStats,
    x: f64,
    half: f64,
    fill: ShapeStyle,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let edge = RGBColor(66, 66, 66);
    let whiskers = [(b.whisker_low, b.q1), (b.q3, b.whisker_high)].map(|(from, to)| PathElement::new(vec![(x, from), (x, to)], edge));
    chart.draw_series(whiskers)?;
    chart.draw_series([b.whisker_low, b.whisker_high].map(|y| PathElement::new(vec![(x - half / 2.0, y), (x + half / 2.0, y)], edge)))?;
    chart.draw_series([Rectangle::new([(x - half, b.q1), (x + half, b.q3)], fill)])?;
    chart.draw_series([Rectangle::new([(x - half, b.q1), (x + half, b.q3)], edge.stroke_width(1))])?;
    chart.draw_series([PathElement::new(vec![(x - half, b.median), (x + half, b.median)], edge.stroke_width(2))])?;
    chart.draw_series(b.outliers.iter().map(|&y| Circle::new((x, y), 2, edge.stroke_width(1))))?;
    Ok(())
}

/// A panel of the figure: a run's boxes (filled) or published ones (hollow).
struct Panel {
    title: String,
    x_desc: String,
    boxes: Vec<BoxStats>,
    published: bool,
}

/// The figure of `runs`, then one panel of published boxes per reference. Each network numbers its
/// features its own way, so panels compare in their ranges, not feature by feature.
pub fn run(runs: &[PathBuf], references: &[PathBuf], out: &Path, title: Option<&str>) -> Result<()> {
    let mut panels = Vec::new();
    for dir in runs {
        let samples = read_samples(dir)?;
        panels.push(Panel {
            title: format!("Latent features, {}", samples.setting),
            x_desc: format!(
                "latent feature ({} samples each, from step {} to {})",
                samples.features[0].len(),
                samples.steps.0,
                samples.steps.1
            ),
            boxes: samples.features.iter().map(|f| BoxStats::of(f).expect("read_samples refuses empty tables")).collect(),
            published: false,
        });
    }
    for path in references {
        let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        panels.push(Panel {
            title: format!("{name} (published)"),
            x_desc: "latent feature".into(),
            boxes: read_reference(path)?,
            published: true,
        });
    }
    // One value scale for all panels, so that they compare at a glance; ±π always in view.
    let extents = panels.iter().flat_map(|p| &p.boxes).flat_map(|b| b.outliers.iter().copied().chain([b.whisker_low, b.whisker_high]));
    let (lo, hi) = extents.fold((-PI, PI), |(a, b), v| (a.min(v), b.max(v)));
    let pad = (hi - lo) * 0.04;

    save_png(out, (560 * panels.len() as u32 + 40, 480), |root| {
        root.fill(&WHITE)?;
        let root = match title {
            Some(title) => root.titled(title, ("sans-serif", 22))?,
            None => root,
        };
        for (area, panel) in root.split_evenly((1, panels.len())).iter().zip(&panels) {
            let n = panel.boxes.len();
            let mut chart = ChartBuilder::on(area)
                .caption(&panel.title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(48)
                .build_cartesian_2d(-0.5..(n as f64 - 0.5), (lo - pad)..(hi + pad))?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(n.min(16))
                .x_label_formatter(&|x| format!("{x:.0}"))
                .x_desc(&panel.x_desc)
                .y_desc("value")
                .light_line_style(RGBColor(235, 235, 235))
                .draw()?;
            for bound in [PI, -PI] {
                let line = DashedLineSeries::new([(-0.5, bound), (n as f64 - 0.5, bound)], 6, 4, BLACK.mix(0.5).stroke_width(1));
                let drawn = chart.draw_series(line)?;
                if bound > 0.0 {
                    drawn.label("±π").legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.mix(0.5)));
                }
            }
            for (i, b) in panel.boxes.iter().enumerate() {
                let fill = if panel.published { WHITE.filled() } else { COLOURS[i % COLOURS.len()].filled() };
                draw_box(&mut chart, b, i as f64, 0.4, fill)?;
            }
            crate::plot::draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        Ok(())
    })?;
    println!("wrote {}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn published_boxes_are_read_and_bad_ones_named() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: &str| {
            let path = dir.path().join(name);
            std::fs::write(&path, text).unwrap();
            path
        };
        const HEADER: &str = "feature,q1,median,q3,whisker_low,whisker_high\n";
        let boxes = read_reference(&write("ok.csv", &format!("{HEADER}0,-1,0,1,-2.5,2\n1,0.5,0.5,0.5,0.5,0.5\n"))).unwrap();
        assert_eq!(boxes.len(), 2);
        assert_eq!((boxes[0].q1, boxes[0].median, boxes[0].q3, boxes[0].whisker_low, boxes[0].whisker_high), (-1.0, 0.0, 1.0, -2.5, 2.0));
        let error = |name: &str, text: &str| format!("{:#}", read_reference(&write(name, text)).err().unwrap());
        assert!(error("h.csv", "env_step,mean\n0,1\n").contains("h.csv: the first line of a box reference"));
        assert!(error("o.csv", &format!("{HEADER}0,1,0,-1,-2,2\n")).contains("o.csv line 2: expected feature 0 and five ordered numbers"));
        assert!(error("f.csv", &format!("{HEADER}0,-1,0,1,-2,2\n2,-1,0,1,-2,2\n")).contains("f.csv line 3: expected feature 1"));
        assert!(error("n.csv", &format!("{HEADER}0,-1,NaN,1,-2,2\n")).contains("line 2"));
        assert!(error("e.csv", HEADER).contains("no boxes"));
        // The published files in results/paper read, 16 boxes each, the hybrid's within about ±π.
        let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../results/paper");
        let hybrid = read_reference(&paper.join("latent-hybrid.csv")).unwrap();
        let classical = read_reference(&paper.join("latent-classical.csv")).unwrap();
        assert_eq!((hybrid.len(), classical.len()), (16, 16));
        assert!(hybrid.iter().all(|b| b.whisker_low > -3.3 && b.whisker_high < 3.2));
        assert!(classical.iter().any(|b| b.whisker_high > 20.0), "the classical bottleneck's features exceed ±π");
    }
}
