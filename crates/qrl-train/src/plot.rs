//! `train plot`: the paper's learning-curve figure as PNG. For each setting (game and preset),
//! the return of every training episode against environment steps, its rolling mean, and
//! across several runs of one setting the mean of their rolling means with a one-standard-
//! deviation band.

use anyhow::{bail, Context, Result};
use clap::Args;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct PlotArgs {
    /// Run folders (each with config.toml and episodes.csv)
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// The PNG to write
    #[arg(long, default_value = "returns.png")]
    out: PathBuf,
    /// Episodes in the rolling mean (default: 10 for Pong, 250 for Breakout, as the paper)
    #[arg(long)]
    window: Option<usize>,
    /// A title over the figure
    #[arg(long)]
    title: Option<String>,
}

struct Curve {
    setting: String,
    game: String,
    /// (env step at the episode's end, return)
    episodes: Vec<(f64, f64)>,
}

fn read_run(dir: &Path) -> Result<Curve> {
    let config_path = dir.join("config.toml");
    let text = std::fs::read_to_string(&config_path).with_context(|| format!("reading {}", config_path.display()))?;
    let config = crate::config::TrainConfig::from_toml(&text).with_context(|| format!("{} is not a run config", config_path.display()))?;
    let csv_path = dir.join("episodes.csv");
    let csv = std::fs::read_to_string(&csv_path).with_context(|| format!("reading {}", csv_path.display()))?;
    let mut episodes = Vec::new();
    for (i, line) in csv.lines().enumerate().skip(1) {
        let cells: Vec<&str> = line.split(',').collect();
        let parse = |k: usize| cells.get(k).and_then(|v| v.parse::<f64>().ok());
        match (parse(1), parse(2)) {
            (Some(step), Some(ret)) => episodes.push((step, ret)),
            _ => bail!("{} line {}: expected env_step and return in columns 2 and 3", csv_path.display(), i + 1),
        }
    }
    Ok(Curve { setting: format!("{} {}", config.game, config.preset), game: config.game.name().into(), episodes })
}

/// Rolling mean over the last `window` episodes, at each episode's end.
fn rolling(episodes: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    (0..episodes.len())
        .map(|i| {
            let from = (i + 1).saturating_sub(window);
            let slice = &episodes[from..=i];
            (episodes[i].0, slice.iter().map(|e| e.1).sum::<f64>() / slice.len() as f64)
        })
        .collect()
}

/// The latest value of a step-sorted curve at `step`: None before its first point and after its
/// last, so that runs are averaged only where all of them have data.
fn at(curve: &[(f64, f64)], step: f64) -> Option<f64> {
    let i = curve.partition_point(|p| p.0 <= step);
    let ended = curve.last().is_none_or(|last| step > last.0);
    (i > 0 && !ended).then(|| curve[i - 1].1)
}

pub fn run(args: PlotArgs) -> Result<()> {
    let curves: Vec<Curve> = args.runs.iter().map(|d| read_run(d)).collect::<Result<_>>()?;
    if curves.iter().all(|c| c.episodes.is_empty()) {
        bail!("no run has finished an episode yet");
    }
    let mut settings: BTreeMap<String, Vec<&Curve>> = BTreeMap::new();
    for c in &curves {
        settings.entry(c.setting.clone()).or_default().push(c);
    }
    let max_step = curves.iter().flat_map(|c| c.episodes.iter().map(|e| e.0)).fold(1.0, f64::max);
    let (lo, hi) = curves.iter().flat_map(|c| c.episodes.iter().map(|e| e.1)).fold((f64::MAX, f64::MIN), |(a, b), r| (a.min(r), b.max(r)));
    let pad = ((hi - lo) * 0.05).max(0.5);

    let root = BitMapBackend::new(&args.out, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let title = args.title.clone().unwrap_or_else(|| "Return of each training episode".into());
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..max_step, (lo - pad)..(hi + pad))?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc("return")
        .x_label_formatter(&|x| match *x {
            x if x >= 1e6 => format!("{:.1}M", x / 1e6),
            x if x >= 1e4 => format!("{:.0}k", x / 1e3),
            x if x >= 1e3 => format!("{:.1}k", x / 1e3),
            x => format!("{x:.0}"),
        })
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;

    let palette = [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(148, 103, 189), RGBColor(255, 127, 14), RGBColor(23, 190, 207)];
    for (k, (setting, runs)) in settings.iter().enumerate() {
        let color = palette[k % palette.len()];
        let window = args.window.unwrap_or(if runs[0].game == "breakout" { 250 } else { 10 });
        let means: Vec<Vec<(f64, f64)>> = runs.iter().map(|r| rolling(&r.episodes, window)).collect();
        if runs.len() == 1 {
            chart.draw_series(LineSeries::new(runs[0].episodes.iter().copied(), color.mix(0.25).stroke_width(1)))?;
            chart
                .draw_series(LineSeries::new(means[0].iter().copied(), color.stroke_width(2)))?
                .label(format!("{setting} (mean of last {window})"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
            continue;
        }
        // Several runs: each run's rolling mean faintly, then the mean and standard deviation of
        // them on a common grid, as far as the shortest run.
        for m in &means {
            chart.draw_series(LineSeries::new(m.iter().copied(), color.mix(0.35).stroke_width(1)))?;
        }
        let grid: Vec<f64> = (0..=300).map(|i| max_step * i as f64 / 300.0).collect();
        let mut band = Vec::new();
        for &step in &grid {
            let values: Vec<f64> = means.iter().filter_map(|m| at(m, step)).collect();
            if values.len() == runs.len() {
                let mean = values.iter().sum::<f64>() / values.len() as f64;
                let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt();
                band.push((step, mean, sd));
            }
        }
        let mut outline: Vec<(f64, f64)> = band.iter().map(|&(s, m, sd)| (s, m + sd)).collect();
        outline.extend(band.iter().rev().map(|&(s, m, sd)| (s, m - sd)));
        chart.draw_series(std::iter::once(Polygon::new(outline, color.mix(0.2).filled())))?;
        chart
            .draw_series(LineSeries::new(band.iter().map(|&(s, m, _)| (s, m)), color.stroke_width(2)))?
            .label(format!("{setting}: mean of {} runs ± sd (window {window})", runs.len()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.9)).border_style(BLACK).position(SeriesLabelPosition::LowerRight).draw()?;
    root.present().with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rolling_means_and_lookups_by_hand() {
        let episodes = [(100.0, -21.0), (200.0, -19.0), (300.0, -17.0)];
        assert_eq!(rolling(&episodes, 2), [(100.0, -21.0), (200.0, -20.0), (300.0, -18.0)]);
        let curve = rolling(&episodes, 10);
        assert_eq!(at(&curve, 50.0), None);
        assert_eq!(at(&curve, 250.0), Some(-20.0));
        assert_eq!(at(&curve, 300.0), Some(-19.0));
        assert_eq!(at(&curve, 301.0), None, "past the run's last episode");
    }
}
