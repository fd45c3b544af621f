//! `train plot --latent`: the paper's appendix H figure. For each run, one box per latent
//! feature over the values `latent.csv` sampled during training (every `latent_every` steps),
//! with ±π marked: the hybrid model's features stay within about ±π, the classical bottleneck's
//! do not. Boxes are drawn as matplotlib draws them (the paper's figure was made with it; see
//! [`BoxStats`]).

use anyhow::{bail, Context, Result};
use plotters::prelude::*;
use qrl_core::stats::BoxStats;
use std::f64::consts::PI;
use std::path::Path;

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
