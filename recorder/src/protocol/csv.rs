//! Timed joint commands from a CSV.

use std::collections::BTreeMap;
use std::path::Path;

use super::{Protocol, ProtocolError};

/// Reads a CSV of timed joint commands: a header `t_s,<joint>,...` where each
/// joint is a name of arm `arm` (`distal`) or `arm{j}/{name}`, then rows of
/// time (s, increasing) and values (SI). An empty cell leaves that joint's
/// waypoints alone. Values are linear between rows, as protocol waypoints are.
/// Values outside the joint limits are kept here: the recorder refuses them
/// when their time comes, and logs them.
pub fn from_csv_str(text: &str, source_name: &str, arm: usize) -> Result<Protocol, ProtocolError> {
    let err = |line: usize, column: usize, key: &str, message: String| ProtocolError::File {
        source_name: source_name.to_owned(),
        line,
        column,
        key: key.to_owned(),
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let Some((hl, header)) = lines.next() else {
        return Err(err(
            1,
            1,
            "header",
            "empty file; expected a header t_s,<joint>,...".into(),
        ));
    };
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    if cols.first() != Some(&"t_s") {
        return Err(err(
            hl + 1,
            1,
            "t_s",
            format!("the first column must be t_s, got `{}`", cols[0]),
        ));
    }
    let mut joints = Vec::new();
    for (c, name) in cols.iter().enumerate().skip(1) {
        let joint = match name.split_once('/') {
            Some((a, j)) if a == format!("arm{arm}") => j.to_owned(),
            Some((a, _)) => {
                return Err(err(
                    hl + 1,
                    c + 1,
                    name,
                    format!("column of `{a}`, but the commands drive arm{arm}"),
                ));
            }
            None if !name.is_empty() => (*name).to_owned(),
            None => return Err(err(hl + 1, c + 1, "header", "empty column name".into())),
        };
        if joints.contains(&joint) {
            return Err(err(hl + 1, c + 1, name, "named twice".into()));
        }
        joints.push(joint);
    }
    let mut waypoints: BTreeMap<String, Vec<(f64, f64)>> = joints.iter().map(|j| (j.clone(), Vec::new())).collect();
    let mut last_t = f64::NEG_INFINITY;
    let mut origins: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (ln, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != cols.len() {
            return Err(err(
                ln + 1,
                1,
                "row",
                format!("{} cells, the header has {}", cells.len(), cols.len()),
            ));
        }
        let t: f64 = cells[0]
            .parse()
            .map_err(|_| err(ln + 1, 1, "t_s", format!("`{}` is not a number", cells[0])))?;
        if !t.is_finite() || t < 0.0 || t <= last_t {
            return Err(err(
                ln + 1,
                1,
                "t_s",
                format!("{t}: times must be finite, from 0 and increasing"),
            ));
        }
        last_t = t;
        for (c, cell) in cells.iter().enumerate().skip(1) {
            if cell.is_empty() {
                continue;
            }
            let v: f64 = cell
                .parse()
                .map_err(|_| err(ln + 1, c + 1, cols[c], format!("`{cell}` is not a number")))?;
            if let Some(w) = waypoints.get_mut(&joints[c - 1]) {
                w.push((t, v));
                origins
                    .entry(joints[c - 1].clone())
                    .or_default()
                    .push(format!("{source_name}:{}", ln + 1));
            }
        }
    }
    if last_t == f64::NEG_INFINITY {
        return Err(err(hl + 1, 1, "rows", "no rows after the header".into()));
    }
    Ok(Protocol {
        name: Path::new(source_name)
            .file_stem()
            .map_or_else(|| source_name.to_owned(), |s| s.to_string_lossy().into_owned()),
        description: format!("timed joint commands from {source_name}"),
        arm,
        waypoints,
        segments: Vec::new(),
        duration_s: last_t,
        tip_waypoints: Vec::new(),
        origins,
    })
}

#[cfg(test)]
mod csv_tests {
    #[test]
    fn csv_commands_load_and_interpolate() {
        let p = super::from_csv_str("t_s,arm1/distal,insertion\n0,0,0\n2,0.5,\n4,0,0.01\n", "cmds.csv", 1).unwrap();
        assert_eq!(p.name, "cmds");
        assert_eq!(p.duration_s, 4.0);
        assert!((p.value("distal", 1.0) - 0.25).abs() < 1e-12);
        // The empty cell leaves insertion linear from 0 s to 4 s.
        assert!((p.value("insertion", 2.0) - 0.005).abs() < 1e-12);
    }

    #[test]
    fn csv_errors_say_where() {
        let e = super::from_csv_str("t_s,distal\n0,0\n0,1\n", "c.csv", 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.csv:3:1") && e.contains("increasing"), "{e}");
        let e = super::from_csv_str("t_s,distal\n0,x\n", "c.csv", 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.csv:2:2"), "{e}");
        let e = super::from_csv_str("t_s,arm2/distal\n0,0\n", "c.csv", 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("arm1"), "{e}");
    }
}
