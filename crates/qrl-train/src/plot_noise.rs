//! `train plot --noise`: a model played on a simulated quantum processor, from the CSVs
//! `scripts/noise-eval` writes (one per game). Per game, the mean return ± std of `train eval`'s
//! episodes against the number of shots each ⟨Z⟩ is estimated from, and against each noise
//! channel's strength on its own, beside the exact circuit's return.

use crate::csv_file::CsvFile;
use crate::plot::save_png;
use anyhow::{bail, Result};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// One `train eval` of the CSV: its setting, shots (None: exact ⟨Z⟩), noise `p1, p2, gamma, r`,
/// and the episodes' mean and standard deviation.
struct Evaluation {
    setting: String,
    shots: Option<f64>,
    noise: [f64; 4],
    mean: f64,
    std: f64,
}

const HEADER: [&str; 6] = ["setting", "shots", "noise", "mean", "std", "returns"];

/// The settings of the one-channel rows, in the order of `Evaluation::noise`, and their legends.
const CHANNELS: [(&str, &str); 4] =
    [("p1", "p1, depolarising"), ("p2", "p2, two-qubit depolarising"), ("gamma", "γ, amplitude damping"), ("r", "r, readout flip")];

const COLOURS: [RGBColor; 4] = [RGBColor(31, 119, 180), RGBColor(255, 127, 14), RGBColor(44, 160, 44), RGBColor(214, 39, 40)];

fn read_evaluations(path: &Path) -> Result<Vec<Evaluation>> {
    let table = CsvFile::read(path)?;
    if table.header != HEADER {
        bail!(
            "{}: the first line must be `{}` (scripts/noise-eval's), found {:?}",
            path.display(),
            HEADER.join(","),
            table.header.join(",")
        );
    }
    let mut evaluations = Vec::new();
    for row in &table.rows {
        let bad = |what: &str| anyhow::anyhow!("{} line {}: {what}", path.display(), row.line);
        let cell = |i: usize| row.cells.get(i).unwrap_or("");
        let number = |i: usize| cell(i).parse::<f64>().ok().filter(|v| v.is_finite());
        let shots = match cell(1) {
            "exact" => None,
            text => Some(
                text.parse::<f64>().ok().filter(|&n| n >= 1.0).ok_or_else(|| bad(&format!("shots is {text:?}, not exact or a count")))?,
            ),
        };
        let strengths: Vec<f64> = cell(2).split(';').filter_map(|v| v.parse().ok()).collect();
        let noise: [f64; 4] = strengths.try_into().map_err(|_| bad(&format!("noise is {:?}, not p1;p2;gamma;r", cell(2))))?;
        let (Some(mean), Some(std)) = (number(3), number(4)) else {
            return Err(bad("mean and std must be numbers"));
        };
        evaluations.push(Evaluation { setting: cell(0).to_string(), shots, noise, mean, std });
    }
    Ok(evaluations)
}

/// Points with error bars, joined by a line; `nudge` multiplies x so that overlapping bars of
/// several series stay apart on a log axis.
fn draw_points<DB: DrawingBackend, X: Ranged<ValueType = f64>>(
    chart: &mut ChartContext<DB, Cartesian2d<X, plotters::coord::types::RangedCoordf64>>,
    points: &[(f64, f64, f64)],
    nudge: f64,
    colour: RGBColor,
    label: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let points: Vec<(f64, f64, f64)> = points.iter().map(|&(x, m, s)| (x * nudge, m, s)).collect();
    chart
        .draw_series(LineSeries::new(points.iter().map(|&(x, m, _)| (x, m)), colour.stroke_width(2)))?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
    chart.draw_series(points.iter().map(|&(x, m, s)| PathElement::new(vec![(x, m - s), (x, m + s)], colour.stroke_width(1))))?;
    chart.draw_series(points.iter().map(|&(x, m, _)| Circle::new((x, m), 4, colour.filled())))?;
    Ok(())
}

/// A dashed line across the panel at a return, e.g. the exact circuit's.
fn draw_level<DB: DrawingBackend, X: Ranged<ValueType = f64>>(
    chart: &mut ChartContext<DB, Cartesian2d<X, plotters::coord::types::RangedCoordf64>>,
    (from, to): (f64, f64),
    level: f64,
    colour: RGBAColor,
    label: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .draw_series(DashedLineSeries::new([(from, level), (to, level)], 8, 5, colour.stroke_width(2)))?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
    Ok(())
}

pub fn run(csvs: &[PathBuf], out: &Path, title: Option<&str>) -> Result<()> {
    let mut games = Vec::new();
    for path in csvs {
        let evaluations = read_evaluations(path)?;
        let Some(exact) = evaluations.iter().find(|e| e.setting == "exact") else {
            bail!("{} has no `exact` row: the noiseless circuit is what the others are drawn against", path.display());
        };
        let game = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        games.push((game, (exact.mean, exact.std), evaluations));
    }
    save_png(out, (1200, 440 * games.len() as u32), |root| {
        root.fill(&WHITE)?;
        let root = match title {
            Some(title) => root.titled(title, ("sans-serif", 22))?,
            None => root,
        };
        let areas = root.split_evenly((games.len(), 2));
        for ((game, (exact, _), evaluations), pair) in games.iter().zip(areas.chunks(2)) {
            let extents = evaluations.iter().flat_map(|e| [e.mean - e.std, e.mean + e.std]);
            let (lo, hi) = extents.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
            let pad = ((hi - lo) * 0.06).max(0.5);
            let returns = (lo - pad)..(hi + pad);
            let black = BLACK.mix(0.6);

            let shots_range = (0.7, 1500.0);
            let mut chart = ChartBuilder::on(&pair[0])
                .caption(format!("{game}: ⟨Z⟩ from N shots"), ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(52)
                .build_cartesian_2d((shots_range.0..shots_range.1).log_scale(), returns.clone())?;
            chart
                .configure_mesh()
                .x_desc("shots per ⟨Z⟩")
                .y_desc("return (mean ± std)")
                .x_label_formatter(&|x| format!("{x:.0}"))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()?;
            draw_level(&mut chart, shots_range, *exact, black, "exact ⟨Z⟩")?;
            let by_shots = |setting: &str| {
                let mut points: Vec<(f64, f64, f64)> =
                    evaluations.iter().filter(|e| e.setting == setting).filter_map(|e| Some((e.shots?, e.mean, e.std))).collect();
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                points
            };
            draw_points(&mut chart, &by_shots("shots"), 1.0, COLOURS[0], "N shots, no noise")?;
            if let Some(hardware) = evaluations.iter().find(|e| e.setting == "hardware") {
                draw_level(&mut chart, shots_range, hardware.mean, COLOURS[3].mix(0.7), "hardware noise, exact ⟨Z⟩")?;
            }
            let hardware_shots = by_shots("hardware+shots");
            if !hardware_shots.is_empty() {
                draw_points(&mut chart, &hardware_shots, 1.1, COLOURS[3], "hardware noise, N shots")?;
            }
            crate::plot::draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;

            let strength_range = (5e-5, 0.2);
            let mut chart = ChartBuilder::on(&pair[1])
                .caption(format!("{game}: one noise channel at a time, exact ⟨Z⟩"), ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(52)
                .build_cartesian_2d((strength_range.0..strength_range.1).log_scale(), returns)?;
            chart
                .configure_mesh()
                .x_desc("the channel's strength")
                .y_desc("return (mean ± std)")
                .x_label_formatter(&|x| format!("{x:.0e}"))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()?;
            draw_level(&mut chart, strength_range, *exact, black, "no noise")?;
            for (k, (setting, legend)) in CHANNELS.iter().enumerate() {
                let mut points: Vec<(f64, f64, f64)> = evaluations
                    .iter()
                    .filter(|e| e.setting == *setting && e.shots.is_none())
                    .map(|e| (e.noise[k], e.mean, e.std))
                    .collect();
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                if !points.is_empty() {
                    draw_points(&mut chart, &points, 1.0 + 0.06 * (k as f64 - 1.5), COLOURS[k], legend)?;
                }
            }
            crate::plot::draw_legend(&mut chart, SeriesLabelPosition::LowerLeft)?;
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
    fn evaluations_are_read_and_bad_rows_named() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: &str| {
            let path = dir.path().join(name);
            std::fs::write(&path, text).unwrap();
            path
        };
        let head = format!("{}\n", HEADER.join(","));
        let rows =
            read_evaluations(&write("ok.csv", &format!("{head}exact,exact,0;0;0;0,19.9,1.51,21;20\nr,100,0;0;0;0.01,18.0,2.0,16;20\n")))
                .unwrap();
        assert_eq!((rows[0].shots, rows[0].mean, rows[0].std), (None, 19.9, 1.51));
        assert_eq!((rows[1].setting.as_str(), rows[1].shots, rows[1].noise), ("r", Some(100.0), [0.0, 0.0, 0.0, 0.01]));
        let error = |name: &str, text: &str| format!("{:#}", read_evaluations(&write(name, text)).err().unwrap());
        assert!(error("h.csv", "setting,mean\n").contains("h.csv: the first line must be"));
        assert!(error("s.csv", &format!("{head}shots,0,0;0;0;0,1,1,1\n")).contains("s.csv line 2: shots is \"0\""));
        assert!(error("n.csv", &format!("{head}p1,exact,0;0;0,1,1,1\n")).contains("n.csv line 2: noise is \"0;0;0\""));
        assert!(error("m.csv", &format!("{head}p1,exact,0;0;0;0,NaN,1,1\n")).contains("m.csv line 2: mean and std"));
        let out = dir.path().join("noise.png");
        let no_exact = write("pong.csv", &format!("{head}r,exact,0;0;0;0.01,18.0,2.0,16;20\n"));
        assert!(format!("{:#}", run(&[no_exact], &out, None).unwrap_err()).contains("has no `exact` row"));
    }
}
