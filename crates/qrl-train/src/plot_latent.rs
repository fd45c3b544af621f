//! `train plot --latent`: the paper's appendix H figure. For each run, one box per latent
//! feature over the values `latent.csv` sampled during training (every `latent_every` steps),
//! with ±π marked: the hybrid model's features stay within about ±π, the classical bottleneck's
//! do not. Boxes are drawn as matplotlib draws them (the paper's figure was made with it):
//! quartiles by linear interpolation, whiskers at the furthest value within 1.5 IQR of the box,
//! the values beyond as points.

use anyhow::{bail, Context, Result};
use plotters::prelude::*;
use std::f64::consts::PI;
use std::path::Path;

/// One box of the figure.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxStats {
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub whisker_low: f64,
    pub whisker_high: f64,
    pub outliers: Vec<f64>,
}

/// The `p` quantile of sorted values by linear interpolation between the closest ranks
/// (numpy's default, which matplotlib's boxplot uses).
fn quantile(sorted: &[f64], p: f64) -> f64 {
    let position = p * (sorted.len() - 1) as f64;
    let (low, high) = (position.floor() as usize, position.ceil() as usize);
    sorted[low] + (sorted[high] - sorted[low]) * (position - low as f64)
}

impl BoxStats {
    /// None for no values.
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let (q1, median, q3) = (quantile(&sorted, 0.25), quantile(&sorted, 0.5), quantile(&sorted, 0.75));
        let reach = 1.5 * (q3 - q1);
        let inside = || sorted.iter().copied().filter(|&v| v >= q1 - reach && v <= q3 + reach);
        Some(Self {
            q1,
            median,
            q3,
            whisker_low: inside().fold(q1, f64::min),
            whisker_high: inside().fold(q3, f64::max),
            outliers: sorted.iter().copied().filter(|&v| v < q1 - reach || v > q3 + reach).collect(),
        })
    }
}

/// A run's latent features: the setting's name and, per feature, every sampled value.
struct Samples {
    setting: String,
    every: u64,
    features: Vec<Vec<f64>>,
}

fn read_samples(dir: &Path) -> Result<Samples> {
    let config = crate::config::TrainConfig::read_run(dir)?;
    let path = dir.join("latent.csv");
    if !path.exists() {
        bail!(
            "{} has no latent.csv: a run writes it from this version of the trainer on, and a mnih model has no latent features",
            dir.display()
        );
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    if header.first() != Some(&"env_step") || header.len() < 2 {
        bail!("{}: the first line must be env_step,latent_0,latent_1,…, found {:?}", path.display(), header.join(","));
    }
    let mut features = vec![Vec::new(); header.len() - 1];
    for (i, line) in lines.enumerate() {
        let cells: Option<Vec<f64>> = line.split(',').map(|v| v.parse::<f64>().ok().filter(|v| v.is_finite())).collect();
        match cells {
            Some(cells) if cells.len() == header.len() => features.iter_mut().zip(&cells[1..]).for_each(|(f, &v)| f.push(v)),
            _ => bail!("{} line {}: expected {} finite numbers, found {line:?}", path.display(), i + 2, header.len()),
        }
    }
    if features[0].is_empty() {
        bail!("{}: no samples yet (one is written every {} steps)", path.display(), config.latent_every);
    }
    Ok(Samples { setting: format!("{} {} ({})", config.game, config.preset, config.model.name()), every: config.latent_every, features })
}

// The colours of the paper's figure, feature after feature.
const COLOURS: [RGBColor; 3] = [RGBColor(46, 125, 174), RGBColor(107, 84, 138), RGBColor(234, 109, 113)];

pub fn run(runs: &[std::path::PathBuf], out: &Path, title: Option<&str>) -> Result<()> {
    let samples: Vec<Samples> = runs.iter().map(|d| read_samples(d)).collect::<Result<_>>()?;
    let boxes: Vec<Vec<BoxStats>> =
        samples.iter().map(|s| s.features.iter().map(|f| BoxStats::of(f).expect("read_samples refuses empty tables")).collect()).collect();
    // One value scale for all panels, so that the runs compare at a glance; ±π always in view.
    let (lo, hi) = samples.iter().flat_map(|s| s.features.iter().flatten()).fold((-PI, PI), |(a, b), &v| (a.min(v), b.max(v)));
    let pad = (hi - lo) * 0.04;

    let root = BitMapBackend::new(out, (560 * samples.len() as u32 + 40, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = match title {
        Some(title) => root.titled(title, ("sans-serif", 22))?,
        None => root,
    };
    for ((area, samples), boxes) in root.split_evenly((1, samples.len())).iter().zip(&samples).zip(&boxes) {
        let n = boxes.len();
        let mut chart = ChartBuilder::on(area)
            .caption(format!("Latent features, {}", samples.setting), ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(48)
            .build_cartesian_2d(-0.5..(n as f64 - 0.5), (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n.min(16))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .x_desc(format!("latent feature ({} samples each, one every {} steps)", samples.features[0].len(), samples.every))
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
        let edge = RGBColor(66, 66, 66);
        for (i, b) in boxes.iter().enumerate() {
            let x = i as f64;
            let colour = COLOURS[i % COLOURS.len()];
            chart.draw_series(
                [(b.whisker_low, b.q1), (b.q3, b.whisker_high)].map(|(from, to)| PathElement::new(vec![(x, from), (x, to)], edge)),
            )?;
            chart.draw_series([b.whisker_low, b.whisker_high].map(|y| PathElement::new(vec![(x - 0.2, y), (x + 0.2, y)], edge)))?;
            chart.draw_series([Rectangle::new([(x - 0.4, b.q1), (x + 0.4, b.q3)], colour.filled())])?;
            chart.draw_series([Rectangle::new([(x - 0.4, b.q1), (x + 0.4, b.q3)], edge.stroke_width(1))])?;
            chart.draw_series([PathElement::new(vec![(x - 0.4, b.median), (x + 0.4, b.median)], edge.stroke_width(2))])?;
            chart.draw_series(b.outliers.iter().map(|&y| Circle::new((x, y), 2, edge.stroke_width(1))))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    root.present().with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_by_hand() {
        // 1..=9: quartiles at ranks 2 and 6 exactly; nothing beyond 1.5 IQR.
        let b = BoxStats::of(&[9.0, 1.0, 5.0, 3.0, 7.0, 2.0, 8.0, 4.0, 6.0]).unwrap();
        assert_eq!((b.q1, b.median, b.q3, b.whisker_low, b.whisker_high), (3.0, 5.0, 7.0, 1.0, 9.0));
        assert!(b.outliers.is_empty());
        // Four values: the quartiles fall between ranks, at positions 0.75, 1.5 and 2.25.
        let b = BoxStats::of(&[1.0, 2.0, 3.0, 100.0]).unwrap();
        assert_eq!((b.q1, b.median, b.q3), (1.75, 2.5, 27.25));
        // Five: IQR 2, so 100 is beyond q3 + 3 and drawn as a point; the whisker stops at 4.
        let b = BoxStats::of(&[1.0, 2.0, 3.0, 4.0, 100.0]).unwrap();
        assert_eq!((b.q1, b.median, b.q3), (2.0, 3.0, 4.0));
        assert_eq!((b.whisker_low, b.whisker_high, b.outliers.clone()), (1.0, 4.0, vec![100.0]));
        let one = BoxStats::of(&[-0.5]).unwrap();
        assert_eq!((one.q1, one.median, one.q3, one.whisker_low, one.whisker_high), (-0.5, -0.5, -0.5, -0.5, -0.5));
        assert_eq!(BoxStats::of(&[]), None);
    }
}
