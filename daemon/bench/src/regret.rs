//! L2's cumulative pseudo-regret over training episodes, the same way for every bench: per
//! episode, (best arm's mean − the credited arm's mean) in the episode's context, with the means
//! estimated from all the training episodes. It stops growing once L2 plays its best arm in every
//! context it meets; its slope over the last tenth of training is what L2 still gives away.

use std::collections::HashMap;
use std::path::Path;

use plotters::prelude::*;

/// One training episode: the context, the arm its reward was credited to, the reward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Credited {
    pub context: u16,
    pub realised: u16,
    pub reward: Option<f64>,
}

/// The cumulative regret after each episode (episodes without a reward add nothing).
pub fn cumulative(eps: &[Credited]) -> Vec<f64> {
    let mut sums: HashMap<(u16, u16), (f64, u32)> = HashMap::new();
    for e in eps {
        if let Some(r) = e.reward {
            let s = sums.entry((e.context, e.realised)).or_default();
            s.0 += r;
            s.1 += 1;
        }
    }
    let mean = |c: u16, a: u16| sums.get(&(c, a)).map(|(s, n)| s / f64::from(*n));
    let mut best: HashMap<u16, f64> = HashMap::new();
    for ((c, _), (s, n)) in &sums {
        let m = s / f64::from(*n);
        let b = best.entry(*c).or_insert(f64::NEG_INFINITY);
        *b = b.max(m);
    }
    let mut total = 0.0;
    eps.iter()
        .map(|e| {
            if let (Some(_), Some(m), Some(b)) = (e.reward, mean(e.context, e.realised), best.get(&e.context)) {
                total += b - m;
            }
            total
        })
        .collect()
}

/// (final cumulative regret, mean regret per episode over the last tenth of training).
pub fn summary(curve: &[f64]) -> (f64, f64) {
    let n = curve.len();
    let last = curve.last().copied().unwrap_or(0.0);
    let k = (n / 10).max(1);
    let before = if n > k { curve[n - k - 1] } else { 0.0 };
    (last, (last - before) / k as f64)
}

/// One panel per series: cumulative regret against the episode number.
pub fn plot(path: &Path, title: &str, series: &[(String, Vec<f64>)]) -> Result<(), String> {
    crate::report::fonts().map_err(|e| e.to_string())?;
    let rows = series.len().max(1);
    let root = BitMapBackend::new(path, (1000, 240 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((rows, 1));
    for (panel, (name, curve)) in panels.iter().zip(series) {
        let n = curve.len().max(2) as f64;
        let ymax = curve.iter().copied().fold(0.0f64, f64::max).max(1e-6) * 1.1;
        let mut chart = ChartBuilder::on(panel)
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(60)
            .caption(format!("{title}: {name}"), ("sans-serif", 16))
            .build_cartesian_2d(0f64..n, 0f64..ymax)
            .map_err(|e| e.to_string())?;
        chart.configure_mesh().x_desc("training episode").y_desc("cumulative regret").label_style(("sans-serif", 12)).draw().map_err(|e| e.to_string())?;
        chart.draw_series(LineSeries::new(curve.iter().enumerate().map(|(i, y)| (i as f64, *y)), RED.stroke_width(2))).map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regret_grows_only_while_a_worse_arm_is_credited() {
        let e = |context, realised, reward| Credited { context, realised, reward: Some(reward) };
        // Context 0: arm 1 (mean 1.0) beats arm 0 (mean 0.5). Context 1 has one arm: no regret.
        let eps = [e(0, 0, 0.5), e(1, 3, 0.2), e(0, 1, 1.0), e(0, 0, 0.5), Credited { context: 0, realised: 0, reward: None }, e(0, 1, 1.0)];
        let c = cumulative(&eps);
        assert_eq!(c, vec![0.5, 0.5, 0.5, 1.0, 1.0, 1.0]);
        let (last, slope) = summary(&c);
        assert_eq!(last, 1.0);
        assert_eq!(slope, 0.0, "the last episode played the best arm");
    }
}
