//! The built-in protocols: the paper's static-model sweeps, FK steps and
//! combined run.

use std::collections::BTreeMap;

use super::{Protocol, REST_S, Segment};

/// Builds a protocol from segments, each moving some joints linearly to
/// targets over its span (SI), starting and ending with [`REST_S`] at home.
pub(super) struct Builder {
    t: f64,
    current: BTreeMap<String, f64>,
    waypoints: BTreeMap<String, Vec<(f64, f64)>>,
    segments: Vec<Segment>,
}

impl Builder {
    pub(super) fn new(joints: &[&str]) -> Builder {
        let mut b = Builder {
            t: 0.0,
            current: BTreeMap::new(),
            waypoints: BTreeMap::new(),
            segments: Vec::new(),
        };
        for j in joints {
            b.current.insert((*j).to_owned(), 0.0);
            b.waypoints.insert((*j).to_owned(), vec![(0.0, 0.0)]);
        }
        b.segment("rest", REST_S, &[]);
        b
    }

    /// A segment of `duration` s in which the joints in `moves` go linearly
    /// from where they are to their targets over the first `ramp` part and hold.
    pub(super) fn segment_with_ramp(&mut self, name: &str, duration: f64, ramp: f64, moves: &[(&str, f64)]) {
        let start = self.t;
        for (joint, target) in moves {
            let from = self.current.get(*joint).copied().unwrap_or(0.0);
            let w = self
                .waypoints
                .entry((*joint).to_owned())
                .or_insert_with(|| vec![(0.0, 0.0)]);
            if w.last().is_some_and(|&(t, _)| t < start) {
                w.push((start, from));
            }
            w.push((start + ramp, *target));
            self.current.insert((*joint).to_owned(), *target);
        }
        self.t += duration;
        self.segments.push(Segment {
            name: name.to_owned(),
            start_s: start,
            end_s: self.t,
        });
    }

    /// Where `joint` is at the end of the segments so far.
    pub(super) fn value(&self, joint: &str) -> f64 {
        self.current.get(joint).copied().unwrap_or(0.0)
    }

    fn segment(&mut self, name: &str, duration: f64, moves: &[(&str, f64)]) {
        self.segment_with_ramp(name, duration, duration, moves);
    }

    pub(super) fn finish(mut self, name: &str, description: &str) -> Protocol {
        let homes: Vec<(String, f64)> = self
            .current
            .iter()
            .filter(|(_, v)| **v != 0.0)
            .map(|(k, _)| (k.clone(), 0.0))
            .collect();
        if !homes.is_empty() {
            let moves: Vec<(&str, f64)> = homes.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            self.segment("home", 10.0, &moves);
        }
        self.segment("rest-end", REST_S, &[]);
        for w in self.waypoints.values_mut() {
            w.push((self.t, w.last().map_or(0.0, |p| p.1)));
            w.dedup_by(|a, b| a.0 == b.0 && a.1 == b.1);
        }
        Protocol {
            name: name.to_owned(),
            description: description.to_owned(),
            arm: 1,
            waypoints: self.waypoints,
            segments: self.segments,
            duration_s: self.t,
            tip_waypoints: Vec::new(),
            origins: Default::default(),
        }
    }
}

const JOINTS: [&str; 4] = ["insertion", "rotation", "proximal", "distal"];

fn sweep(name: &str, description: &str, joint: &str, amplitude: f64, cycles: usize, half_period_s: f64) -> Protocol {
    let mut b = Builder::new(&JOINTS);
    for c in 1..=cycles {
        b.segment(&format!("cycle-{c}-up"), half_period_s, &[(joint, amplitude)]);
        b.segment(&format!("cycle-{c}-down"), half_period_s, &[(joint, 0.0)]);
    }
    b.finish(name, description)
}

fn steps(name: &str, description: &str, joint: &str, targets: &[(f64, &str)]) -> Protocol {
    let mut b = Builder::new(&JOINTS);
    for (value, label) in targets {
        b.segment_with_ramp(label, 30.0, 10.0, &[(joint, *value)]);
        b.segment_with_ramp(&format!("{label}-return"), 20.0, 10.0, &[(joint, 0.0)]);
    }
    b.finish(name, description)
}

/// The built-in protocols, in the order `cannula protocols` lists them.
pub fn builtin() -> Vec<Protocol> {
    let deg = f64::to_radians;
    let mm = |v: f64| v * 1e-3;
    let mut out = vec![
        sweep(
            "proximal-sweep",
            "static model: proximal 0→30°→0, four cycles",
            "proximal",
            deg(30.0),
            4,
            20.0,
        ),
        sweep(
            "distal-sweep",
            "static model: distal 0→60°→0, four cycles",
            "distal",
            deg(60.0),
            4,
            20.0,
        ),
        sweep(
            "rotation-sweep",
            "static model: rotation 0→360°→0, three cycles",
            "rotation",
            deg(360.0),
            3,
            40.0,
        ),
        sweep(
            "insertion-sweep",
            "static model: insertion 0→40 mm→0, three cycles",
            "insertion",
            mm(40.0),
            3,
            20.0,
        ),
        steps(
            "fk-proximal",
            "FK steps: proximal at 5, 15, 25°",
            "proximal",
            &[(deg(5.0), "5deg"), (deg(15.0), "15deg"), (deg(25.0), "25deg")],
        ),
        steps(
            "fk-distal",
            "FK steps: distal at 5, 15, 25°",
            "distal",
            &[(deg(5.0), "5deg"), (deg(15.0), "15deg"), (deg(25.0), "25deg")],
        ),
        steps(
            "fk-rotation",
            "FK steps: rotation at 5, 15, 25°",
            "rotation",
            &[(deg(5.0), "5deg"), (deg(15.0), "15deg"), (deg(25.0), "25deg")],
        ),
        steps(
            "fk-insertion",
            "FK steps: insertion at 5, 15, 25 mm",
            "insertion",
            &[(mm(5.0), "5mm"), (mm(15.0), "15mm"), (mm(25.0), "25mm")],
        ),
    ];
    // The paper's combined run: 10 mm insertion, 8° proximal, 50° distal, 90°
    // rotation, applied in turn, 620 s in all.
    let mut b = Builder::new(&JOINTS);
    b.segment_with_ramp("insertion", 120.0, 40.0, &[("insertion", mm(10.0))]);
    b.segment_with_ramp("proximal", 120.0, 40.0, &[("proximal", deg(8.0))]);
    b.segment_with_ramp("distal", 120.0, 40.0, &[("distal", deg(50.0))]);
    b.segment_with_ramp("rotation", 120.0, 40.0, &[("rotation", deg(90.0))]);
    b.segment_with_ramp(
        "return",
        120.0,
        60.0,
        &[
            ("insertion", 0.0),
            ("proximal", 0.0),
            ("distal", 0.0),
            ("rotation", 0.0),
        ],
    );
    out.push(b.finish(
        "combined",
        "the paper's 620 s combined run: 10 mm, 8°, 50°, 90° applied in turn",
    ));
    // A workspace sweep: full rotations at a few insertion and bend settings.
    let mut b = Builder::new(&JOINTS);
    for (i, (ins, prox, dist)) in [(20.0, 0.0, 60.0), (20.0, 30.0, -75.0), (40.0, 15.0, 30.0)]
        .iter()
        .enumerate()
    {
        b.segment(
            &format!("pose-{}", i + 1),
            20.0,
            &[
                ("insertion", mm(*ins)),
                ("proximal", deg(*prox)),
                ("distal", deg(*dist)),
            ],
        );
        b.segment(&format!("spin-{}", i + 1), 60.0, &[("rotation", deg(360.0))]);
        b.segment(&format!("unspin-{}", i + 1), 20.0, &[("rotation", 0.0)]);
    }
    out.push(b.finish("workspace-sweep", "full rotations at three insertion and bend settings"));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use cannula_model::Robot;

    #[test]
    fn combined_lasts_620_s_and_rests_at_both_ends() {
        let p = builtin().into_iter().find(|p| p.name == "combined").unwrap();
        assert!((p.duration_s - 620.0).abs() < 1e-9, "{}", p.duration_s);
        for j in JOINTS {
            assert_eq!(p.value(j, 0.0), 0.0);
            assert_eq!(p.value(j, REST_S), 0.0);
            assert_eq!(p.value(j, 615.0), 0.0);
        }
        assert!((p.value("insertion", 130.0) - 0.010).abs() < 1e-12);
        assert!((p.value("distal", 400.0) - 50f64.to_radians()).abs() < 1e-12);
        assert!((p.value("rotation", 480.0) - 90f64.to_radians()).abs() < 1e-12);
        let names: Vec<&str> = p.segments.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "rest",
                "insertion",
                "proximal",
                "distal",
                "rotation",
                "return",
                "rest-end"
            ]
        );
    }

    #[test]
    fn every_builtin_fits_the_three_arm_tool() {
        let robot = Robot::three_arm_tool();
        for p in builtin() {
            p.check(&robot).unwrap_or_else(|e| panic!("{}: {e}", p.name));
            assert!(
                p.segments.first().is_some_and(|s| s.name == "rest" && s.end_s >= 5.0),
                "{}",
                p.name
            );
            assert!(p.segments.windows(2).all(|w| w[0].end_s == w[1].start_s), "{}", p.name);
        }
    }
}
