//! The delay's seed: the lag that best lines up the tracked tip's speed with
//! the speed of the nominal model's tip (a mix of the joints' speeds, in one
//! unit), by cross-correlation. Speeds are independent of the registration.

use nalgebra::Vector3;

use super::PreparedLog;

const GRID_NS: i64 = 10_000_000;
const SMOOTH: usize = 10;
/// Lags searched, s.
pub const SEARCH_S: (f64, f64) = (0.0, 1.0);

fn resample(t_ns: &[i64], p: &[Vector3<f64>], grid: &[i64]) -> Vec<Vector3<f64>> {
    let mut i = 0;
    grid.iter()
        .map(|&t| {
            while i + 1 < t_ns.len() && t_ns[i + 1] <= t {
                i += 1;
            }
            if i + 1 >= t_ns.len() || t <= t_ns[i] {
                return p[i];
            }
            let w = (t - t_ns[i]) as f64 / (t_ns[i + 1] - t_ns[i]).max(1) as f64;
            p[i] + (p[i + 1] - p[i]) * w
        })
        .collect()
}

/// Speed (m/s) of a path sampled every GRID_NS, after a moving average.
fn speed(p: &[Vector3<f64>]) -> Vec<f64> {
    let n = p.len();
    let mut smooth = Vec::with_capacity(n);
    let mut acc = Vector3::zeros();
    for k in 0..n {
        acc += p[k];
        if k >= SMOOTH {
            acc -= p[k - SMOOTH];
        }
        smooth.push(acc / (k.min(SMOOTH - 1) + 1) as f64);
    }
    let dt = GRID_NS as f64 * 1e-9;
    (0..n)
        .map(|k| {
            let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
            if b == a {
                0.0
            } else {
                (smooth[b] - smooth[a]).norm() / ((b - a) as f64 * dt)
            }
        })
        .collect()
}

/// The lag (s) maximising the correlation of tracked with model tip speed
/// over all logs; `None` when nothing moves.
pub fn seed_lag(logs: &[PreparedLog], model_positions: &[Vec<Vector3<f64>>]) -> Option<f64> {
    let lags: Vec<i64> = ((SEARCH_S.0 * 100.0).round() as i64..=(SEARCH_S.1 * 100.0).round() as i64).collect();
    let mut num = vec![0.0; lags.len()];
    let mut den_a = vec![0.0; lags.len()];
    let mut den_b = vec![0.0; lags.len()];
    for (log, model) in logs.iter().zip(model_positions) {
        let (t0, t1) = (log.tip_t_ns[0], log.tip_t_ns[log.tip_t_ns.len() - 1]);
        let grid: Vec<i64> = (0..=((t1 - t0) / GRID_NS)).map(|k| t0 + k * GRID_NS).collect();
        if grid.len() < 4 * SMOOTH {
            continue;
        }
        let tracked = speed(&resample(&log.tip_t_ns, &log.tracked_ref, &grid));
        let modelled = speed(&resample(&log.tip_t_ns, model, &grid));
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (ma, mb) = (mean(&tracked), mean(&modelled));
        for (k, &lag) in lags.iter().enumerate() {
            // tracked(t) against model(t − lag).
            for (i, tr) in tracked.iter().enumerate() {
                let j = i as i64 - lag;
                if j < 0 || j as usize >= grid.len() {
                    continue;
                }
                let (a, b) = (tr - ma, modelled[j as usize] - mb);
                num[k] += a * b;
                den_a[k] += a * a;
                den_b[k] += b * b;
            }
        }
    }
    let mut best: Option<(f64, f64)> = None;
    for (k, &lag) in lags.iter().enumerate() {
        if den_a[k] <= 0.0 || den_b[k] <= 0.0 {
            continue;
        }
        let r = num[k] / (den_a[k] * den_b[k]).sqrt();
        if best.is_none_or(|(_, b)| r > b) {
            best = Some((lag as f64 * GRID_NS as f64 * 1e-9, r));
        }
    }
    best.map(|(lag, _)| lag)
}
