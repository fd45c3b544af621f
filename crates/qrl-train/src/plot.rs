//! `train plot`: the paper's learning-curve figure as PNG. For each setting (game and preset, and
//! the noise and shots the circuit was read with where not exact), the return of every training
//! episode against environment steps, its rolling mean, and across several runs of one setting
//! the mean of their rolling means with a one-standard-deviation band. Settings come in the order
//! of the paper's table, coloured as its figures (the first blue, the second grey), and published
//! curves (`--reference`, e.g. the paper's own in `results/paper/`) can be drawn under them,
//! dashed. A run that `stop_dead_after` ended (its conv stack dead, so its policy could not
//! change again) is held at its last rolling mean to its `total_steps`, dashed, so that the band
//! over its setting's runs neither stops nor drops it there. `--latent` draws the other figure of
//! training the paper shows, the latent features' distributions (see `plot_latent`).

use crate::csv_file::CsvFile;
use anyhow::{bail, Result};
use clap::Args;
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct PlotArgs {
    /// Run folders (each with config.toml and episodes.csv), or a sweep's folder (its runs)
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// How runs are drawn: `preset`, the runs of a game and preset as the mean ± sd of their
    /// rolling means; `run`, each run's own curve
    #[arg(long, value_enum, default_value_t = By::Preset)]
    by: By,
    /// The PNG to write
    #[arg(long, default_value = "returns.png")]
    out: PathBuf,
    /// Episodes in the rolling mean (default: 10 for Pong, 250 for Breakout, as the paper)
    #[arg(long)]
    window: Option<usize>,
    /// A title over the figure
    #[arg(long)]
    title: Option<String>,
    /// A published curve to draw under the runs: a CSV with columns env_step, mean and
    /// optionally sd (as `results/paper/pong-mnih.csv`); may be given several times
    #[arg(long)]
    reference: Vec<PathBuf>,
    /// Multiplies the reference curves' steps: 4 draws a curve whose steps count train
    /// iterations of 4 environment steps (TF-Agents' train-step axis) in environment steps
    #[arg(long, default_value_t = 1.0, value_parser = positive_scale)]
    reference_step_scale: f64,
    /// Draw the distributions of the latent features the runs sampled during training
    /// (latent.csv: the paper's appendix H), one panel per run, instead of the returns. With
    /// --reference, published boxes (as results/paper/latent-hybrid.csv) in a panel of their own
    #[arg(long, conflicts_with_all = ["window", "reference_step_scale"])]
    latent: bool,
    /// Draw a model's returns on a simulated quantum processor instead: RUNS are the CSVs of
    /// `scripts/noise-eval` (one per game, named after it), each drawn against shots and against
    /// each noise channel's strength
    #[arg(long, conflicts_with_all = ["window", "reference_step_scale", "reference", "latent"])]
    noise: bool,
}

#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
enum By {
    Preset,
    Run,
}

fn positive_scale(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("expected a positive number, found {text:?}")),
    }
}

/// A published learning curve: (env step, mean return, standard deviation).
struct Reference {
    label: String,
    points: Vec<(f64, f64, f64)>,
}

impl Reference {
    /// The points up to `max_step` and, where the curve goes on, one interpolated at it: the
    /// line reaches the figure's edge (plotters would pin a point beyond it to the edge).
    fn within(&self, max_step: f64) -> Vec<(f64, f64, f64)> {
        let end = self.points.partition_point(|p| p.0 <= max_step);
        let mut points = self.points[..end].to_vec();
        if let (Some(&(s0, m0, d0)), Some(&(s1, m1, d1))) = (points.last(), self.points.get(end)) {
            let t = (max_step - s0) / (s1 - s0);
            points.push((max_step, m0 + t * (m1 - m0), d0 + t * (d1 - d0)));
        }
        points
    }

    fn scale_steps(&mut self, factor: f64) {
        if factor != 1.0 {
            self.points.iter_mut().for_each(|p| p.0 *= factor);
            self.label = format!("{}, steps x{factor}", self.label);
        }
    }
}

fn read_reference(path: &Path) -> Result<Reference> {
    let table = CsvFile::read(path)?;
    let header: Vec<&str> = table.header.iter().map(String::as_str).collect();
    if !matches!(header[..], ["env_step", "mean"] | ["env_step", "mean", "sd"]) {
        bail!(
            "{}: a reference curve's first line must be `env_step,mean` or `env_step,mean,sd`, found {:?}",
            path.display(),
            table.header.join(",")
        );
    }
    let mut points: Vec<(f64, f64, f64)> = Vec::new();
    for (line, c) in table.finite_rows(&format!("{} finite numbers", table.header.len()))? {
        if points.last().is_some_and(|p| c[0] <= p.0) {
            bail!("{} line {line}: env_step {} does not follow the previous one; the steps must increase", path.display(), c[0]);
        }
        points.push((c[0], c[1], c.get(2).copied().unwrap_or(0.0)));
    }
    if points.is_empty() {
        bail!("{}: the reference curve has no points", path.display());
    }
    let label = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    Ok(Reference { label, points })
}

struct Curve {
    setting: String,
    game: String,
    order: usize,
    /// (env step at the episode's end, return)
    episodes: Vec<(f64, f64)>,
    /// For a run ended by a dead conv stack: the step its last rolling mean is held to, its
    /// `total_steps`.
    held_until: Option<f64>,
}

fn read_run(dir: &Path) -> Result<Curve> {
    let config = crate::config::TrainConfig::read_run(dir)?;
    let table = CsvFile::read(&dir.join("episodes.csv"))?;
    let (step, ret) = (table.column("env_step")?, table.column("return")?);
    let mut episodes = Vec::new();
    for row in &table.rows {
        match (table.number(row, step)?, table.number(row, ret)?) {
            (Some(step), Some(ret)) => episodes.push((step, ret)),
            _ => bail!("{} line {}: an episode needs its env_step and return", table.path().display(), row.line),
        }
    }
    let stack_died = crate::sweep::stack_died_since(dir, &config).is_some();
    Ok(Curve {
        setting: format!("{} {}", config.game, config.setting()),
        game: config.game.name().into(),
        order: preset_order(&config.preset),
        episodes,
        held_until: stack_died.then_some(config.total_steps as f64),
    })
}

/// Where a preset stands in the paper's table (docs/paper.md): settings are drawn in that order.
fn preset_order(preset: &str) -> usize {
    crate::config::PRESETS.iter().position(|(name, _)| *name == preset).unwrap_or(usize::MAX)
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

/// A run's rolling mean as a setting's band reads it: one ended by a dead conv stack holds its last
/// mean to `until`, its total_steps, so that the band neither stops there nor drops the run.
fn held_to(mean: &[(f64, f64)], until: Option<f64>) -> Vec<(f64, f64)> {
    let mut held = mean.to_vec();
    if let (Some(until), Some(&(_, last))) = (until, mean.last()) {
        held.push((until, last));
    }
    held
}

/// (step, mean, sd) of the runs' means at each grid step where every run has one.
fn band(means: &[Vec<(f64, f64)>], grid: &[f64]) -> Vec<(f64, f64, f64)> {
    let mut band = Vec::new();
    for &step in grid {
        let values: Vec<f64> = means.iter().filter_map(|m| at(m, step)).collect();
        if values.len() == means.len() {
            let (mean, sd) = crate::eval::mean_std(&values);
            band.push((step, mean, sd));
        }
    }
    band
}

/// The outline of a mean ± sd band over (step, mean, sd) points: along the top, back along the bottom.
fn band_outline(points: &[(f64, f64, f64)]) -> Vec<(f64, f64)> {
    let top = points.iter().map(|&(s, m, sd)| (s, m + sd));
    top.chain(points.iter().rev().map(|&(s, m, sd)| (s, m - sd))).collect()
}

pub fn run(args: PlotArgs) -> Result<()> {
    if args.latent {
        return crate::plot_latent::run(&args.runs, &args.reference, &args.out, args.title.as_deref());
    }
    if args.noise {
        return crate::plot_noise::run(&args.runs, &args.out, args.title.as_deref());
    }
    if let Some(window) = args.window {
        crate::eval::at_least_one("--window", window as u64)?;
    }
    let mut folders = Vec::new();
    for path in &args.runs {
        if path.join(crate::config::RUN_CONFIG_FILE).exists() {
            folders.push(path.clone());
        } else {
            let runs = crate::table::run_folders(path).unwrap_or_default();
            if runs.is_empty() {
                bail!("{} is not a run folder: it has no config.toml (nor any run folder in it)", path.display());
            }
            folders.extend(runs.into_iter().filter(|run| run.join("episodes.csv").exists()));
        }
    }
    let mut curves: Vec<Curve> = folders.iter().map(|d| read_run(d)).collect::<Result<_>>()?;
    if args.by == By::Run {
        for (curve, folder) in curves.iter_mut().zip(&folders) {
            curve.setting = folder.file_name().map_or_else(|| folder.display().to_string(), |n| n.to_string_lossy().into_owned());
        }
    }
    if curves.iter().all(|c| c.episodes.is_empty()) {
        bail!("no run has finished an episode yet");
    }
    let mut settings: BTreeMap<(String, usize, String), Vec<&Curve>> = BTreeMap::new();
    for c in &curves {
        settings.entry((c.game.clone(), c.order, c.setting.clone())).or_default().push(c);
    }
    // The runs set the x range, so a longer published curve is cut at the runs' end.
    let max_step = curves.iter().flat_map(|c| c.episodes.iter().map(|e| e.0).chain(c.held_until)).fold(1.0, f64::max);
    let mut references: Vec<Reference> = args.reference.iter().map(|p| read_reference(p)).collect::<Result<_>>()?;
    for reference in &mut references {
        reference.scale_steps(args.reference_step_scale);
        reference.points = reference.within(max_step);
    }
    let reference_returns = references.iter().flat_map(|r| r.points.iter().flat_map(|p| [p.1 - p.2, p.1 + p.2]));
    let (lo, hi) = curves
        .iter()
        .flat_map(|c| c.episodes.iter().map(|e| e.1))
        .chain(reference_returns)
        .fold((f64::MAX, f64::MIN), |(a, b), r| (a.min(r), b.max(r)));
    let pad = ((hi - lo) * 0.05).max(0.5);

    save_png(&args.out, (1000, 600), |root| {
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

        for reference in &references {
            chart.draw_series(std::iter::once(Polygon::new(band_outline(&reference.points), BLACK.mix(0.08).filled())))?;
            chart
                .draw_series(DashedLineSeries::new(reference.points.iter().map(|&(s, m, _)| (s, m)), 6, 4, BLACK.stroke_width(2)))?
                .label(format!("{} (published)", reference.label))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 8, y)], BLACK.stroke_width(2)));
        }

        // The paper's colours: the hybrid baseline blue, the classical reference grey.
        let palette = [
            RGBColor(31, 119, 180),
            RGBColor(110, 110, 110),
            RGBColor(214, 39, 40),
            RGBColor(44, 160, 44),
            RGBColor(148, 103, 189),
            RGBColor(255, 127, 14),
        ];
        for (k, ((_, _, setting), runs)) in settings.iter().enumerate() {
            let color = palette[k % palette.len()];
            let window = args.window.unwrap_or(if runs[0].game == "breakout" { 250 } else { 10 });
            let means: Vec<Vec<(f64, f64)>> = runs.iter().map(|r| rolling(&r.episodes, window)).collect();
            let held: Vec<Vec<(f64, f64)>> = means.iter().zip(runs.iter()).map(|(m, run)| held_to(m, run.held_until)).collect();
            let mut labelled = false;
            for (m, run) in means.iter().zip(runs.iter()) {
                if let (Some(until), Some(&(end, last))) = (run.held_until, m.last()) {
                    let style = color.mix(0.6).stroke_width(2);
                    let drawn = chart.draw_series(DashedLineSeries::new([(end, last), (until, last)], 6, 4, style))?;
                    if !std::mem::replace(&mut labelled, true) {
                        drawn
                            .label(format!("{setting}: conv stack dead, held"))
                            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 8, y)], color.mix(0.6).stroke_width(2)));
                    }
                }
            }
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
            let band = band(&held, &grid);
            chart.draw_series(std::iter::once(Polygon::new(band_outline(&band), color.mix(0.2).filled())))?;
            chart
                .draw_series(LineSeries::new(band.iter().map(|&(s, m, _)| (s, m)), color.stroke_width(2)))?
                .label(format!("{setting}: mean of {} runs ± sd (window {window})", runs.len()))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        draw_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        Ok(())
    })?;
    let drawn: Vec<String> = settings
        .iter()
        .map(|((_, _, setting), runs)| match runs.len() {
            1 => format!("{setting} (1 run)"),
            n => format!("{setting} ({n} runs)"),
        })
        .collect();
    println!("wrote {}: {}", args.out.display(), drawn.join(", "));
    for (curve, folder) in curves.iter().zip(&folders) {
        if let (Some(until), Some(&(end, _))) = (curve.held_until, curve.episodes.last()) {
            println!("{}: its conv stack died; held at its last mean from step {end} to {until}, dashed", folder.display());
        }
    }
    Ok(())
}

/// The figures' legend: the series' labels in a white box at `position`.
pub fn draw_legend<'a, 'b: 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, CT>,
    position: SeriesLabelPosition,
) -> Result<()> {
    chart.configure_series_labels().background_style(WHITE.mix(0.9)).border_style(BLACK).position(position).draw()?;
    Ok(())
}

/// Draws a figure of `size` pixels with `draw` and writes it to `out` as PNG, atomically: a figure
/// that fails to draw or to write leaves any old one whole.
pub fn save_png(
    out: &Path,
    (width, height): (u32, u32),
    draw: impl FnOnce(DrawingArea<BitMapBackend<'_>, Shift>) -> Result<()>,
) -> Result<()> {
    let mut pixels = vec![0; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (width, height)).into_drawing_area();
        draw(root.clone())?;
        root.present()?;
    }
    let mut png = Vec::new();
    let mut encoder = png::Encoder::new(&mut png, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    // Figures are committed: the smallest file is worth the few milliseconds.
    encoder.set_compression(png::Compression::Best);
    encoder.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(&pixels)?;
    writer.finish()?;
    crate::persist::write_atomic(out, &png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_figure_is_written_whole_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("figure.png");
        save_png(&out, (4, 3), |root| Ok(root.fill(&RED)?)).unwrap();
        let written = std::fs::read(&out).unwrap();
        let mut reader = png::Decoder::new(std::io::Cursor::new(&written)).read_info().unwrap();
        let mut pixels = vec![0; reader.output_buffer_size()];
        reader.next_frame(&mut pixels).unwrap();
        assert_eq!(pixels, [255, 0, 0].repeat(4 * 3));

        let failed = save_png(&out, (4, 3), |_| bail!("the data ran out")).unwrap_err();
        assert_eq!(failed.to_string(), "the data ran out");
        assert_eq!(std::fs::read(&out).unwrap(), written, "a figure that fails leaves the old one");
        assert_eq!(dir.path().read_dir().unwrap().count(), 1, "and no temporary file");
        let nowhere = dir.path().join("no-such-folder/figure.png");
        let unwritable = format!("{:#}", save_png(&nowhere, (4, 3), |_| Ok(())).unwrap_err());
        assert!(unwritable.starts_with(&format!("writing {}: No such file", nowhere.display())), "{unwritable}");
    }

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

    #[test]
    fn a_band_holds_a_dead_stacks_run_to_its_end_by_hand() {
        let died = [(100.0, 1.0), (200.0, 3.0)];
        let lived = vec![(100.0, -1.0), (200.0, 1.0), (300.0, 3.0), (400.0, 5.0)];
        let grid = [100.0, 200.0, 300.0, 400.0];
        assert_eq!(held_to(&died, None), died, "a run that ran to its end is its mean");
        let held = held_to(&died, Some(400.0));
        assert_eq!(held, [(100.0, 1.0), (200.0, 3.0), (400.0, 3.0)]);
        // At 300 and 400 the held run's 3 beside the live one's 3 and 5: means 3 and 4, sd 0 and 1.
        assert_eq!(band(&[held, lived.clone()], &grid), [(100.0, 0.0, 1.0), (200.0, 2.0, 1.0), (300.0, 3.0, 0.0), (400.0, 4.0, 1.0)]);
        assert_eq!(band(&[died.to_vec(), lived], &grid).len(), 2, "unheld, the band stops where the dead run's mean does");
    }

    #[test]
    fn settings_follow_the_papers_table() {
        assert!(preset_order("q-baseline") < preset_order("q-1c"));
        assert!(preset_order("q-2c") < preset_order("c-baseline"));
        assert!(preset_order("c-2") < preset_order("mnih"));
        assert_eq!(preset_order("not-a-preset"), usize::MAX);
    }

    #[test]
    fn reference_curves_are_read_and_bad_ones_named() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: &str| {
            let path = dir.path().join(name);
            std::fs::write(&path, text).unwrap();
            path
        };
        let with_sd = read_reference(&write("pong-mnih.csv", "env_step,mean,sd\n0,-18.5,1.25\n10000,-20,0.5\n")).unwrap();
        assert_eq!(with_sd.label, "pong-mnih");
        assert_eq!(with_sd.points, [(0.0, -18.5, 1.25), (10000.0, -20.0, 0.5)]);
        let mut mean_only = read_reference(&write("m.csv", "env_step,mean\n5,1\n")).unwrap();
        assert_eq!(mean_only.points, [(5.0, 1.0, 0.0)]);
        assert_eq!(with_sd.within(2500.0), [(0.0, -18.5, 1.25), (2500.0, -18.875, 1.0625)], "cut where the runs end");
        assert_eq!(with_sd.within(1e9), with_sd.points);
        assert_eq!(with_sd.within(-1.0), [], "the runs end before the curve starts");
        mean_only.scale_steps(4.0);
        assert_eq!((mean_only.label.as_str(), mean_only.points[0]), ("m, steps x4", (20.0, 1.0, 0.0)));

        let error = |name: &str, text: &str| format!("{:#}", read_reference(&write(name, text)).err().unwrap());
        assert!(error("h.csv", "episode,env_step,return\n1,2,3\n").contains("first line must be `env_step,mean`"));
        assert!(error("l.csv", "env_step,mean,sd\n0,1,2\n10,oops,2\n").contains("l.csv line 3: expected 3 finite numbers"));
        assert!(error("n.csv", "env_step,mean\n0,NaN\n").contains("line 2"));
        assert!(error("s.csv", "env_step,mean,sd\n0,1\n").contains("line 2"));
        assert!(error("e.csv", "env_step,mean\n").contains("no points"));
        assert!(error("o.csv", "env_step,mean\n10,1\n5,2\n").contains("o.csv line 3: env_step 5 does not follow the previous one"));
        assert!(error("empty.csv", "").contains("first line must be"));
        assert!(format!("{:#}", read_reference(&dir.path().join("absent.csv")).err().unwrap()).contains("reading"));
    }
}
