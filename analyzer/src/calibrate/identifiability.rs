//! What the logs can and cannot fix: the parameters' covariance from the SVD
//! of the scaled Jacobian, the combinations they leave free, and the design
//! criterion a protocol is judged by.
//!
//! Scaled: column `a` of the Jacobian times parameter `a`'s typical change
//! (`ParamSpec::scale`), so that every column is in mm of tip motion per
//! typical change and the singular values compare parameters of different
//! units. With `J_s = U Σ Vᵀ` and σ² the residual variance, the covariance of
//! the scaled parameters is `σ² Σ_k v_k v_kᵀ / σ_k²` over the singular values
//! above [`RELATIVE_TOLERANCE`] × the largest; the rest are directions the logs
//! do not fix at all. A covariance made so is positive semi-definite, so every
//! correlation it gives lies in [−1, 1] (Cauchy–Schwarz).

use nalgebra::DMatrix;

/// Singular values below this fraction of the largest are taken as zero.
pub const RELATIVE_TOLERANCE: f64 = 1e-7;
/// A combination whose standard error (in typical changes) exceeds this is
/// reported as not fixed by the logs.
pub const POORLY_FIXED: f64 = 1.0;
/// A parameter takes part in a combination when its coefficient (scaled) is
/// at least this fraction of the largest.
const PART: f64 = 0.2;

/// A combination of parameters the logs cannot fix.
#[derive(Debug, Clone, PartialEq)]
pub struct Combination {
    /// (parameter, coefficient in its own SI unit per unit of the first), the
    /// first with coefficient 1: moving the parameters along these together
    /// changes the residuals by (almost) nothing.
    pub terms: Vec<(String, f64)>,
    /// Its standard error in typical changes, or `None` where the logs do not
    /// fix it at all (a singular value of zero).
    pub std_scales: Option<f64>,
}

impl Combination {
    /// `distal.length_m − 0.95 tip.length_m`.
    pub fn text(&self) -> String {
        let mut s = String::new();
        for (k, (name, c)) in self.terms.iter().enumerate() {
            let magnitude = c.abs();
            let coefficient = if (magnitude - 1.0).abs() < 5e-4 {
                String::new()
            } else {
                format!("{} ", significant(magnitude))
            };
            match (k, *c < 0.0) {
                (0, false) => s.push_str(&format!("{coefficient}{name}")),
                (0, true) => s.push_str(&format!("−{coefficient}{name}")),
                (_, false) => s.push_str(&format!(" + {coefficient}{name}")),
                (_, true) => s.push_str(&format!(" − {coefficient}{name}")),
            }
        }
        s
    }
}

/// Three significant digits, without an exponent for ordinary magnitudes.
fn significant(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    if (1e-4..1e6).contains(&v.abs()) {
        format!("{v:.digits$}")
    } else {
        format!("{v:.2e}")
    }
}

/// Singular vector `v` (scaled) as a combination: the parameters with at
/// least [`PART`] of its largest coefficient, largest first, each in its
/// own unit per unit of the first; and those parameters' indices.
fn combination(v: &[f64], names: &[String], scales: &[f64], std_scales: Option<f64>) -> (Vec<usize>, Combination) {
    let lead = v.iter().copied().map(f64::abs).fold(0.0, f64::max);
    let mut parts: Vec<usize> = (0..v.len()).filter(|&a| v[a].abs() >= PART * lead).collect();
    parts.sort_by(|&a, &b| v[b].abs().total_cmp(&v[a].abs()));
    let unit = parts.first().map_or(1.0, |&f| v[f] * scales[f]);
    let terms = parts
        .iter()
        .map(|&a| (names[a].clone(), v[a] * scales[a] / unit))
        .collect();
    (parts, Combination { terms, std_scales })
}

/// The covariance of a fit and what it leaves free.
#[derive(Debug, Clone)]
pub struct Identifiability {
    /// Covariance in the parameters' own units, over the columns given.
    pub covariance: DMatrix<f64>,
    /// Correlations (within [−1, 1]).
    pub correlation: DMatrix<f64>,
    /// Columns that take part in a combination the logs do not fix at all:
    /// their standard errors say nothing.
    pub unfixed: Vec<bool>,
    pub combinations: Vec<Combination>,
    /// The direction of the smallest singular value, written as a combination.
    pub weakest: Option<Combination>,
    /// The singular values of the scaled Jacobian / √(residuals): RMS
    /// residual change (mm) of a unit of each direction, largest first.
    pub singular_rms_mm: Vec<f64>,
}

/// The SVD of `columns` (each the residuals' derivative in the parameter's
/// own unit, `names` and `scales` alike indexed) with residual variance
/// `sigma2`. `None` when there are no more residuals than columns.
pub fn analyze(columns: &[Vec<f64>], names: &[String], scales: &[f64], sigma2: f64) -> Option<Identifiability> {
    let n = columns.len();
    let m = columns.first().map_or(0, Vec::len);
    if n == 0 || m <= n || columns.iter().any(|c| c.len() != m) {
        return None;
    }
    let js = DMatrix::<f64>::from_fn(m, n, |i, a| columns[a][i] * scales[a]);
    if !js.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = js.svd(false, true);
    let v_t = svd.v_t?;
    let sv = svd.singular_values;
    let top = sv.iter().copied().fold(0.0, f64::max);
    let mut order: Vec<usize> = (0..sv.len()).collect();
    order.sort_by(|&a, &b| sv[b].total_cmp(&sv[a]));
    let mut cov_s = DMatrix::<f64>::zeros(n, n);
    let mut unfixed = vec![false; n];
    let mut combinations = Vec::new();
    for &k in &order {
        let s = sv[k];
        let v: Vec<f64> = (0..n).map(|a| v_t[(k, a)]).collect();
        let kept = top > 0.0 && s > RELATIVE_TOLERANCE * top;
        if kept {
            for a in 0..n {
                for b in 0..n {
                    cov_s[(a, b)] += sigma2 * v[a] * v[b] / (s * s);
                }
            }
        }
        let std_scales = kept.then(|| (sigma2.max(0.0)).sqrt() / s);
        if std_scales.is_none_or(|x| x > POORLY_FIXED) {
            let (parts, c) = combination(&v, names, scales, std_scales);
            if !kept {
                for a in parts {
                    unfixed[a] = true;
                }
            }
            combinations.push(c);
        }
    }
    let weakest = order
        .last()
        .map(|&k| combination(&(0..n).map(|a| v_t[(k, a)]).collect::<Vec<_>>(), names, scales, None).1);
    let covariance = DMatrix::<f64>::from_fn(n, n, |a, b| cov_s[(a, b)] * scales[a] * scales[b]);
    let correlation = DMatrix::<f64>::from_fn(n, n, |a, b| {
        let d = (cov_s[(a, a)] * cov_s[(b, b)]).sqrt();
        if a == b {
            1.0
        } else if d > 0.0 {
            (cov_s[(a, b)] / d).clamp(-1.0, 1.0)
        } else {
            0.0
        }
    });
    Some(Identifiability {
        covariance,
        correlation,
        unfixed,
        combinations,
        weakest,
        singular_rms_mm: order.iter().map(|&k| sv[k] / (m as f64).sqrt()).collect(),
    })
}

/// How well a set of logs can identify the calibrated model, from the scaled
/// Jacobian of the tip positions at the probe point: the design criterion
/// `identify` was made for.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    /// Parameters judged (every one asked for but those the registration absorbs).
    pub parameters: usize,
    /// The smallest singular value of the scaled Jacobian / √(residuals): the
    /// RMS tip motion (mm) of the combination of typical changes the logs see
    /// least (E-optimality).
    pub min_rms_mm: f64,
    /// The mean log10 of the singular values / √(residuals) (mm): the log of
    /// the scaled information's determinant per parameter (D-optimality).
    pub mean_log10_rms_mm: f64,
    /// Directions that move the tip by less than the excitation threshold.
    pub blind_directions: usize,
    /// The combination seen least.
    pub weakest: String,
}

/// The design criterion of the forward-difference columns `columns` (each
/// already a change of one typical step, so scaled; mm).
pub fn design(columns: &[Vec<f64>], names: &[String], threshold_mm: f64) -> Option<Design> {
    let ones = vec![1.0; columns.len()];
    let id = analyze(columns, names, &ones, 1.0)?;
    let n = id.singular_rms_mm.len();
    let floor = 1e-12;
    let min = id.singular_rms_mm.last().copied().unwrap_or(0.0);
    let weakest = id.weakest.as_ref().map(Combination::text).unwrap_or_default();
    Some(Design {
        parameters: n,
        min_rms_mm: min,
        mean_log10_rms_mm: id.singular_rms_mm.iter().map(|s| s.max(floor).log10()).sum::<f64>() / n as f64,
        blind_directions: id.singular_rms_mm.iter().filter(|&&s| s < threshold_mm).count(),
        weakest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two columns that are the same up to a factor, and one apart: the
    /// combination is found with its coefficient, its parameters are unfixed,
    /// and the covariance of the third is the closed form σ² / |c|².
    #[test]
    fn a_rank_deficient_pair_is_named_with_its_coefficient_and_the_rest_is_exact() {
        let m = 200;
        let a: Vec<f64> = (0..m).map(|i| ((i as f64) * 0.37).sin()).collect();
        let b: Vec<f64> = a.iter().map(|x| 0.5 * x).collect();
        let c: Vec<f64> = (0..m).map(|i| ((i as f64) * 1.91).cos()).collect();
        // Make c orthogonal to a, so that its variance is the closed form.
        let dot: f64 = a.iter().zip(&c).map(|(x, y)| x * y).sum::<f64>() / a.iter().map(|x| x * x).sum::<f64>();
        let c: Vec<f64> = c.iter().zip(&a).map(|(y, x)| y - dot * x).collect();
        let names = vec!["p.a".to_owned(), "p.b".to_owned(), "p.c".to_owned()];
        let id = analyze(&[a, b, c.clone()], &names, &[1.0, 1.0, 1.0], 0.04).unwrap();
        assert_eq!(id.unfixed, vec![true, true, false]);
        let combo = id.combinations.iter().find(|c| c.std_scales.is_none()).unwrap();
        // Residuals unchanged along δa = 1, δb = −2 (a + 0.5 b = 0 ⇒ b = −2 a).
        assert_eq!(combo.terms[0].0, "p.b");
        assert!((combo.terms[1].1 - -0.5).abs() < 1e-9, "{combo:?}");
        assert_eq!(combo.text(), "p.b − 0.500 p.a");
        let cc: f64 = c.iter().map(|x| x * x).sum();
        assert!((id.covariance[(2, 2)] - 0.04 / cc).abs() < 1e-12 * (0.04 / cc));
        for v in id.correlation.iter() {
            assert!((-1.0..=1.0).contains(v));
        }
    }

    /// Two nearly equal columns: a correlation near −1, never beyond it.
    #[test]
    fn near_equal_columns_correlate_near_minus_one_and_never_beyond() {
        let m = 500;
        let a: Vec<f64> = (0..m).map(|i| ((i as f64) * 0.11).sin()).collect();
        let b: Vec<f64> = a
            .iter()
            .enumerate()
            .map(|(i, x)| x + 1e-3 * ((i as f64) * 2.3).cos())
            .collect();
        let names = vec!["a".to_owned(), "b".to_owned()];
        let id = analyze(&[a, b], &names, &[1.0, 2.0], 1e-4).unwrap();
        let r = id.correlation[(0, 1)];
        assert!((-1.0..-0.99).contains(&r), "{r}");
    }
}
