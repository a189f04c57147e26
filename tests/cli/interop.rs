//! Interoperability with tools that are not ours: mcap-ros2-support, Foxglove's
//! decoders (node), `rerun mcap convert`, `rerun rrd verify` and the Rerun SDK, evo, pyarrow; and logs written
//! by another tool, whose tables are checked against an independent computation.

use std::process::Command;

use crate::util::*;

#[test]
fn mcap_ros2_support_reads_every_topic() {
    let log = shared_log("combined");
    let v: serde_json::Value = serde_json::from_str(&run_py("read_log.py", &[log.to_str().unwrap()])).unwrap();
    let counts = &v["counts"];
    assert_eq!(counts["/cannula/joints/commanded"], 62_001);
    assert_eq!(counts["/cannula/motors/encoders"], 62_001);
    assert_eq!(counts["/tracker/frames"], 24_801);
    let first = &v["first"];
    let names = first["/cannula/joints/commanded"]["name"].as_array().unwrap();
    assert_eq!(names.len(), 12);
    assert_eq!(names[0], "arm1/insertion");
    assert_eq!(names[11], "arm3/distal");
    assert_eq!(first["/cannula/joints/commanded"]["stamp_sec"], 1_767_225_600);
    assert_eq!(
        first["/cannula/motors/encoders"]["counts"].as_array().unwrap().len(),
        12
    );
    let sensors = first["/tracker/frames"]["sensors"].as_array().unwrap();
    assert_eq!(sensors.len(), 2);
    assert_eq!(sensors[0]["name"], "reference");
    assert_eq!(sensors[1]["name"], "tip");
    // The tip sits about 0.3 m in front of the field generator.
    let z = sensors[1]["z"].as_f64().unwrap();
    assert!(sensors[1]["status"] != 1 || (-0.4..-0.2).contains(&z), "{z}");
    assert_eq!(first["/tracker/tip_in_reference"]["frame_id"], "reference");
    assert_eq!(first["/tf_static"]["parent"], "base");
}

#[test]
fn foxglove_decoders_read_every_message_of_every_topic() {
    // A twin log in format 1.1 (each topic in chunks of its own, overlapping in time).
    let log = shared_log("fk-distal");
    let o = Command::new("node")
        .arg(repo().join("tests/interop/foxglove_decode.mjs"))
        .arg(&log)
        .env("NODE_PATH", node_modules())
        .output()
        .expect("node runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let fox: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // mcap-ros2-support's counts, a second reader that is not ours.
    let py: serde_json::Value = serde_json::from_str(&run_py("read_log.py", &[log.to_str().unwrap()])).unwrap();
    let counts = py["counts"].as_object().unwrap();
    assert_eq!(counts.len(), 6, "{counts:?}");
    assert_eq!(fox["indexed"].as_object().unwrap(), counts, "the indexed reader");
    assert_eq!(fox["stream"].as_object().unwrap(), counts, "the stream reader");
    let total: u64 = counts.values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(fox["statistics"].as_u64(), Some(total));
    assert_eq!(fox["out_of_order"], 0, "the indexed reader yields in log time");
    // More chunks than seconds: one per topic per second.
    assert!(fox["chunks"].as_u64().unwrap() > 4 * 170, "{}", fox["chunks"]);
    let first = &fox["first"];
    let names = first["/cannula/joints/commanded"]["name"].as_array().unwrap();
    assert_eq!((names.len(), &names[0]), (12, &serde_json::json!("arm1/insertion")));
    assert_eq!(
        first["/cannula/joints/commanded"]["header"]["stamp"]["sec"],
        1_767_225_600
    );
    assert_eq!(
        first["/cannula/motors/encoders"]["counts"].as_array().unwrap().len(),
        12
    );
    let sensors = first["/tracker/frames"]["sensors"].as_array().unwrap();
    assert_eq!(
        (&sensors[0]["name"], &sensors[1]["name"]),
        (&"reference".into(), &"tip".into())
    );
    assert_eq!(first["/tracker/tip_in_reference"]["header"]["frame_id"], "reference");
    assert_eq!(first["/tf_static"]["transforms"][0]["child_frame_id"], "reference");
}

#[test]
fn rerun_mcap_convert_turns_topics_into_scalars_and_poses() {
    let log = shared_log("fk-proximal");
    let d = tempdir();
    let out = d.path().join("conv.rrd");
    let o = Command::new(venv_tool("rerun"))
        .args(["mcap", "convert"])
        .arg(&log)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_str(&run_py("rrd_entities.py", &[out.to_str().unwrap()])).unwrap();
    let e = &v["entities"];
    let has = |entity: &str, component: &str| {
        e[entity]
            .as_array()
            .is_some_and(|c| c.iter().any(|x| x.as_str() == Some(component)))
    };
    assert!(has("/cannula/joints/commanded/position", "Scalars:scalars"), "{e}");
    assert!(has("/cannula/joints/measured/position", "Scalars:scalars"), "{e}");
    assert!(has("/tracker/tip_in_reference", "InstancePoses3D:translations"), "{e}");
}

#[test]
fn evo_reads_the_tip_trajectory() {
    let log = shared_log("fk-insertion");
    let d = tempdir();
    let o = Command::new(venv_tool("evo_traj"))
        .args(["bag2"])
        .arg(&log)
        .args(["/tracker/tip_in_reference", "--save_as_tum"])
        .current_dir(d.path())
        .env("MPLBACKEND", "Agg")
        .env("HOME", d.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let tum = std::fs::read_to_string(d.path().join("tracker_tip_in_reference.tum")).unwrap();
    let info = stdout(&cannula(d.path(), &["info", log.to_str().unwrap()]));
    let expected: usize = info
        .lines()
        .find(|l| l.trim_start().starts_with("/tracker/tip_in_reference"))
        .and_then(|l| l.split_whitespace().nth(2))
        .and_then(|n| n.parse().ok())
        .unwrap();
    assert_eq!(tum.lines().count(), expected);
    // TUM: t x y z qx qy qz qw; the first stamp is the log's start.
    let first: Vec<f64> = tum
        .lines()
        .next()
        .unwrap()
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    assert!((first[0] - 1_767_225_600.0).abs() < 1.0);
}

#[test]
fn every_rrd_we_write_verifies_and_holds_the_entities() {
    let d = tempdir();
    let o = cannula(
        d.path(),
        &["replay", shared_log("combined").to_str().unwrap(), "--rrd", "c.rrd"],
    );
    assert_code(&o, 0);
    let o = cannula(d.path(), &["workspace", "--rrd", "w.rrd"]);
    assert_code(&o, 0);
    for f in ["c.rrd", "w.rrd"] {
        let o = Command::new(venv_tool("rerun"))
            .args(["rrd", "verify"])
            .arg(d.path().join(f))
            .output()
            .unwrap();
        assert!(o.status.success(), "{f}: {}", String::from_utf8_lossy(&o.stderr));
    }
    let v: serde_json::Value =
        serde_json::from_str(&run_py("rrd_entities.py", &[d.path().join("c.rrd").to_str().unwrap()])).unwrap();
    let e = v["entities"].as_object().unwrap();
    for entity in [
        "/world/major_cannula",
        "/world/reference",
        "/world/arm1/backbone",
        "/world/arm2/backbone",
        "/world/arm3/backbone",
        "/world/arm1/tip_frame",
        "/world/tip/tracked",
        "/world/tip/model",
        "/world/tip/tracked_path",
        "/world/tip/error",
        "/plots/tip/x",
        "/plots/tip/z",
        "/plots/error",
        "/plots/joints/arm1/deg",
        "/plots/joints/arm3/mm",
        "/errors/table",
    ] {
        assert!(
            e.contains_key(entity),
            "{entity} missing; have {:?}",
            e.keys().collect::<Vec<_>>()
        );
    }
    assert!(e["/world/arm1/backbone"].to_string().contains("LineStrips3D:strips"));
    // The series that share an entity keep their names (the plots' legends).
    for entity in ["/plots/tip/x", "/plots/error", "/plots/joints/arm1/deg"] {
        assert!(
            e[entity].to_string().contains("SeriesLines:names"),
            "{entity}: {}",
            e[entity]
        );
    }
    assert!(e["/errors/table"].to_string().contains("TextDocument:text"));
    let timelines: Vec<&str> = v["timelines"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|t| t.as_str())
        .collect();
    assert!(
        timelines.contains(&"log_time") && timelines.contains(&"device_time"),
        "{timelines:?}"
    );
    assert_eq!(v["blueprints"], 1);
    let w: serde_json::Value =
        serde_json::from_str(&run_py("rrd_entities.py", &[d.path().join("w.rrd").to_str().unwrap()])).unwrap();
    assert!(w["entities"].as_object().unwrap().contains_key("/world/arm3/workspace"));
}

#[test]
fn foreign_log_matches_an_independent_computation() {
    let d = tempdir();
    let log = d.path().join("foreign.mcap");
    let expected = d.path().join("expected.json");
    run_py("foreign_log.py", &[log.to_str().unwrap(), expected.to_str().unwrap()]);
    let want: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&expected).unwrap()).unwrap();
    let base = [
        "errors",
        log.to_str().unwrap(),
        "--joints-topic",
        "/robot/joint_states",
        "--tip-topic",
        "/em/tip",
        "--arm",
        "2",
        "--align",
        "rigid",
        "--format",
        "json",
    ];
    // Without its topics named, the log's own are listed (none of ours is in it).
    let o = cannula(d.path(), &["errors", log.to_str().unwrap()]);
    assert_code(&o, 1);
    assert!(
        stderr(&o).contains(
            "no joint topic `/cannula/joints/commanded` (the log has: /em/tip, /robot/joint_states); name it with --joints-topic"
        ),
        "{}",
        stderr(&o)
    );
    // Without the name mapping, the joints do not match the robot: a clear error.
    let o = cannula(d.path(), &base);
    assert_code(&o, 1);
    assert!(
        stderr(&o).contains("joint names on /robot/joint_states do not match the robot: missing arm2/insertion"),
        "{}",
        stderr(&o)
    );
    let mut args = base.to_vec();
    let maps = [
        "insertion=arm2_insertion_joint",
        "rotation=arm2_rotation_joint",
        "proximal=arm2_proximal_joint",
        "distal=arm2_distal_joint",
    ];
    for m in &maps {
        args.extend(["--joint-name", m]);
    }
    let o = cannula(d.path(), &args);
    assert_code(&o, 0);
    let rows: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    for axis in ["x", "y", "z", "norm"] {
        let row = rows
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["kind"] == "tip" && r["axis"] == axis && r["segment"] == "all")
            .unwrap();
        assert_eq!(row["samples"], want[axis]["samples"], "{axis}");
        for stat in ["rmse", "mae", "max"] {
            let (got, exp) = (row[stat].as_f64().unwrap(), want[axis][stat].as_f64().unwrap());
            assert!(
                (got - exp).abs() < 1e-3,
                "{axis} {stat}: ours {got} mm, independent {exp} mm"
            );
        }
    }
    // Its replay draws arm 2 from the mapped names: the plotted distal joint
    // passes through every sample of the log as mcap-ros2-support reads it
    // (it was drawn at 0 rad, the other arms' default, before 2026-12-18).
    let mut replay: Vec<&str> = vec!["replay", log.to_str().unwrap()];
    // The topics, arm and alignment of `base` (not its format), and the names.
    replay.extend(base[2..10].iter().copied().chain(args[base.len()..].iter().copied()));
    replay.extend(["--rrd", "foreign.rrd"]);
    assert_code(&cannula(d.path(), &replay), 0);
    let deg = (180.0 / std::f64::consts::PI).to_string();
    for (joint, entity, series, scale) in [
        (
            "arm2_distal_joint",
            "/plots/joints/arm2/deg",
            "distal_deg",
            deg.as_str(),
        ),
        ("arm2_insertion_joint", "/plots/joints/arm2/mm", "insertion_mm", "1000"),
    ] {
        let rrd = d.path().join("foreign.rrd");
        let plot: serde_json::Value = serde_json::from_str(&run_py(
            "rrd_joint_plot.py",
            &[
                log.to_str().unwrap(),
                "/robot/joint_states",
                joint,
                rrd.to_str().unwrap(),
                entity,
                series,
                scale,
            ],
        ))
        .unwrap();
        assert!(plot["max_abs_diff"].as_f64().unwrap() < 1e-9, "{entity}: {plot}");
        assert!(plot["samples"].as_u64().unwrap() > 1000, "{plot}");
    }
    // The log names arm 2's joints only: arms 1 and 3 are not drawn (they
    // were drawn at home, where nothing said they were).
    let rrd = d.path().join("foreign.rrd");
    let v: serde_json::Value = serde_json::from_str(&run_py("rrd_rows.py", &[rrd.to_str().unwrap()])).unwrap();
    let entities: Vec<&String> = v["rows"].as_object().unwrap().keys().collect();
    assert!(
        entities.iter().any(|e| e.as_str() == "/world/arm2/backbone"),
        "{entities:?}"
    );
    assert!(
        !entities.iter().any(|e| e.contains("arm1/") || e.contains("arm3/")),
        "{entities:?}"
    );
    // The joints' tabs open on the analyzed arm's.
    let b: serde_json::Value = serde_json::from_str(&run_py("rrd_blueprint.py", &[rrd.to_str().unwrap()])).unwrap();
    let containers = b["containers"].as_object().unwrap();
    let tabs: Vec<&serde_json::Value> = containers
        .values()
        .filter(|c| !c["ContainerBlueprint:active_tab"].is_null())
        .collect();
    assert_eq!(tabs.len(), 1, "{containers:?}");
    // Each component's value is the list of its batch.
    let active = tabs[0]["ContainerBlueprint:active_tab"][0].as_str().unwrap();
    let opened = &containers[&format!("/{}", active.trim_start_matches('/'))];
    assert_eq!(opened["ContainerBlueprint:display_name"][0], "arm 2", "{containers:?}");
    // The same log with lz4 chunks (as other MCAP writers make them) gives the same table.
    let lz4 = d.path().join("foreign-lz4.mcap");
    run_py(
        "foreign_log.py",
        &[lz4.to_str().unwrap(), expected.to_str().unwrap(), "--lz4"],
    );
    let mut args_lz4 = args.clone();
    args_lz4[1] = lz4.to_str().unwrap();
    let o2 = cannula(d.path(), &args_lz4);
    assert_code(&o2, 0);
    assert_eq!(stdout(&o2).replace("foreign-lz4.mcap", "foreign.mcap"), stdout(&o));
    // The lag and gain error make errors of a millimetre or so: the check is not trivial.
    assert!(want["norm"]["rmse"].as_f64().unwrap() > 0.3);
    // A log with no tip topic.
    let notip = d.path().join("notip.mcap");
    run_py(
        "foreign_log.py",
        &[notip.to_str().unwrap(), expected.to_str().unwrap(), "--no-tip"],
    );
    let mut args2 = args.clone();
    args2[1] = notip.to_str().unwrap();
    let o = cannula(d.path(), &args2);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("no tracked tip topic `/em/tip`"), "{}", stderr(&o));
}

#[test]
fn parquet_output_reads_in_pyarrow() {
    let d = tempdir();
    let log = shared_log("fk-distal");
    let o = cannula(
        d.path(),
        &[
            "errors",
            log.to_str().unwrap(),
            "--format",
            "parquet",
            "--out",
            "t.parquet",
        ],
    );
    assert_code(&o, 0);
    let csv = stdout(&cannula(
        d.path(),
        &["errors", log.to_str().unwrap(), "--format", "csv"],
    ));
    let script = "import sys, pyarrow.parquet as pq; t = pq.read_table(sys.argv[1]); print(t.num_rows, ','.join(t.column_names))";
    let o = Command::new(python())
        .args(["-c", script])
        .arg(d.path().join("t.parquet"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    let (n, cols) = out.trim().split_once(' ').unwrap();
    assert_eq!(n.parse::<usize>().unwrap(), csv.lines().count() - 1);
    assert_eq!(
        cols,
        "log,protocol,segment,arm,joints,align,kind,axis,unit,rmse,mae,max,samples"
    );
}

#[test]
fn archive_parquet_reads_in_duckdb() {
    let d = tempdir();
    let archive = d.path().join("archive");
    std::fs::create_dir_all(&archive).unwrap();
    for p in ["fk-distal", "fk-proximal", "fk-rotation"] {
        std::fs::copy(shared_log(p), archive.join(format!("{p}.mcap"))).unwrap();
    }
    let o = cannula(
        d.path(),
        &["errors", "archive", "--format", "parquet", "--out", "a.parquet"],
    );
    assert_code(&o, 0);
    let csv = stdout(&cannula(d.path(), &["errors", "archive", "--format", "csv"]));
    let script = "import sys, duckdb; c = duckdb.connect(); \
        r = c.execute(f\"select count(*), count(distinct log), sum(samples) from '{sys.argv[1]}'\").fetchone(); \
        t = c.execute(f\"select typeof(rmse), typeof(samples) from '{sys.argv[1]}' limit 1\").fetchone(); \
        print(r[0], r[1], r[2], t[0], t[1])";
    let o = std::process::Command::new(python())
        .args(["-c", script])
        .arg(d.path().join("a.parquet"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    let f: Vec<&str> = out.split_whitespace().collect();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(f[0].parse::<usize>().unwrap(), rows.len());
    assert_eq!(f[1], "3");
    let samples: u64 = rows.iter().map(|r| r[12].parse::<u64>().unwrap()).sum();
    assert_eq!(f[2].parse::<u64>().unwrap(), samples);
    assert_eq!((f[3], f[4]), ("DOUBLE", "UBIGINT"));
}

#[test]
fn the_replay_blueprint_opens_on_the_tip_paths_and_the_logs_span() {
    // Read back with Rerun's own Python SDK; the log's stamps with mcap-ros2-support.
    let d = tempdir();
    let log = shared_log("fk-distal");
    let rrd = d.path().join("f.rrd");
    let o = cannula(
        d.path(),
        &["replay", log.to_str().unwrap(), "--rrd", rrd.to_str().unwrap()],
    );
    assert_code(&o, 0);
    let v: serde_json::Value = serde_json::from_str(&run_py(
        "rrd_blueprint.py",
        &[rrd.to_str().unwrap(), log.to_str().unwrap()],
    ))
    .unwrap();
    let views = v["views"].as_object().unwrap();
    let stamps: Vec<i64> = v["stamps_ns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_i64().unwrap())
        .collect();
    let name = |path: &str| {
        views[path]["ViewBlueprint:display_name"][0]
            .as_str()
            .unwrap_or("")
            .to_owned()
    };
    let plots: Vec<&String> = views
        .keys()
        .filter(|p| views[p.as_str()]["ViewBlueprint:class_identifier"][0] == "TimeSeries")
        .collect();
    assert_eq!(plots.len(), 3 + 1 + 3 * 2, "tip x, y, z, error, two per arm: {plots:?}");
    for p in &plots {
        let range = &views[&format!("{p}/TimeAxis")]["TimeAxis:view_range"][0];
        assert_eq!(
            [range["start"].as_i64().unwrap(), range["end"].as_i64().unwrap()],
            [stamps[0], stamps[1]],
            "{}: the time axis is the log's span of stamps",
            name(p)
        );
    }
    let scene: Vec<&String> = views
        .keys()
        .filter(|p| views[p.as_str()]["ViewBlueprint:class_identifier"][0] == "3D")
        .collect();
    assert_eq!(scene.len(), 1);
    let eye = &views[&format!("{}/EyeControls3D", scene[0])];
    let vec3 = |k: &str| -> Vec<f64> {
        eye[k][0]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (target, position) = (vec3("EyeControls3D:look_target"), vec3("EyeControls3D:position"));
    // fk-distal bends arm 1's distal joint up to 25°: the paths lie within a
    // few mm of its home tip.
    let fk: serde_json::Value = serde_json::from_str(&stdout(&cannula(
        d.path(),
        &[
            "fk",
            "--arm",
            "1",
            "--insertion-mm",
            "0",
            "--rotation-deg",
            "0",
            "--proximal-deg",
            "0",
            "--distal-deg",
            "0",
            "--json",
        ],
    )))
    .unwrap();
    let home: Vec<f64> = fk["position_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let dist = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    assert!(
        dist(&target, &home) < 6.0,
        "looks at {target:?}, arm 1's home tip is {home:?}"
    );
    let away = dist(&target, &position);
    assert!(
        (20.0..120.0).contains(&away),
        "the eye is {away} mm from what it looks at"
    );
}
