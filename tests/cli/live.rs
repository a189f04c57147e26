//! `record --live` against a headless viewer (`rerun --serve-grpc --save`,
//! rerun-sdk 0.36.3): the saved stream holds every joint sample and tracked
//! tip, read back with the Rerun SDK; a viewer that is absent or goes away
//! costs a warning, never the recording.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{assert_code, cannula, free_port, run_py, stderr, stdout, tempdir, venv_tool};

struct Viewer(Child);

impl Drop for Viewer {
    fn drop(&mut self) {
        // The venv's `rerun` is a launcher with the server as its child: kill the group.
        let _ = Command::new("kill")
            .args(["-s", "KILL", "--", &format!("-{}", self.0.id())])
            .status();
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn serve(port: u16, save: &std::path::Path) -> Viewer {
    use std::os::unix::process::CommandExt;
    let child = Command::new(venv_tool("rerun"))
        .args(["--serve-grpc", "--port", &port.to_string(), "--save"])
        .arg(save)
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("rerun starts");
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "rerun --serve-grpc did not listen on {port}");
        std::thread::sleep(Duration::from_millis(100));
    }
    Viewer(child)
}

fn stop(mut v: Viewer) {
    // SIGINT lets rerun flush the saved file.
    let _ = Command::new("kill")
        .args(["-s", "INT", "--", &format!("-{}", v.0.id())])
        .status();
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if let Ok(Some(_)) = v.0.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = v.0.kill();
}

fn short(dir: &std::path::Path) -> String {
    let p = dir.join("short.toml");
    std::fs::write(
        &p,
        "name = \"short\"\n[joints]\ndistal_deg = [[0, 0], [1.5, 0], [3, 30], [4.5, 0], [5, 0]]\n",
    )
    .unwrap();
    p.display().to_string()
}

fn count(info: &str, topic: &str) -> u64 {
    info.lines()
        .find(|l| l.trim_start().starts_with(topic))
        .and_then(|l| l.split_whitespace().nth(2))
        .and_then(|n| n.parse().ok())
        .unwrap()
}

#[test]
fn live_view_streams_the_replay_to_a_viewer() {
    let dir = tempdir();
    let port = free_port();
    let saved = dir.path().join("live.rrd");
    let viewer = serve(port, &saved);
    let log = dir.path().join("live.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            &short(dir.path()),
            "--realtime",
            "--live",
            &format!("rerun+http://127.0.0.1:{port}/proxy"),
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    std::thread::sleep(Duration::from_millis(500));
    stop(viewer);
    let info = stdout(&cannula(dir.path(), &["info", log.to_str().unwrap()]));
    let joints = count(&info, "/cannula/joints/measured");
    let tips = count(&info, "/tracker/tip_in_reference");
    let v: serde_json::Value =
        serde_json::from_str(&run_py("rrd_rows.py", &[saved.to_str().unwrap(), "--plotted"])).unwrap();
    let rows = |e: &str| v["rows"][e].as_u64().unwrap_or(0);
    // Every arm is drawn at most at 25 Hz of log time, from joints at 100 Hz,
    // and only when its joints change: arm 1 bends for 3 s of the 5 (75
    // backbones), arms 2 and 3 rest (one backbone each, and one per window
    // the live view sent).
    let quarter = joints as f64 / 4.0;
    for arm in 1..=3 {
        let drawn = rows(&format!("/world/arm{arm}/backbone")) as f64;
        assert!(
            drawn >= 1.0 && drawn <= quarter + 3.0,
            "{drawn} backbones for {joints} joint samples: {v}"
        );
    }
    assert!(rows("/world/arm1/backbone") >= 40, "{v}");
    // Every measured joint sample reached the viewer: the plotted line passes
    // through each (read with mcap-ros2-support), and each of its rows is one.
    let plot: serde_json::Value = serde_json::from_str(&run_py(
        "rrd_joint_plot.py",
        &[
            log.to_str().unwrap(),
            "/cannula/joints/measured",
            "arm1/distal",
            saved.to_str().unwrap(),
            "/plots/joints/arm1/deg",
            "distal_deg",
            &(180.0 / std::f64::consts::PI).to_string(),
        ],
    ))
    .unwrap();
    assert_eq!(plot["samples"].as_u64(), Some(joints), "{plot}");
    assert!(plot["max_abs_diff"].as_f64().unwrap() < 1e-9, "{plot}");
    // Every tracked tip inside the joint stream, once.
    for e in ["/plots/error", "/plots/tip/x", "/plots/tip/z"] {
        let n = rows(e);
        assert!(n <= tips && n + 3 >= tips, "{e}: {n} rows for {tips} tips: {v}");
    }
    assert!(rows("/world/major_cannula") >= 1, "{v}");
}

#[test]
fn an_absent_or_vanishing_viewer_costs_a_warning_only() {
    let dir = tempdir();
    let log = dir.path().join("a.mcap");
    let port = free_port();
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            &short(dir.path()),
            "--live",
            &format!("rerun+http://127.0.0.1:{port}/proxy"),
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    assert!(stderr(&o).contains("no Rerun viewer at"), "{}", stderr(&o));
    assert_code(&cannula(dir.path(), &["errors", log.to_str().unwrap()]), 0);

    // The viewer goes away two seconds in.
    let viewer = serve(port, &dir.path().join("gone.rrd"));
    let log = dir.path().join("b.mcap");
    let rec = Command::new(crate::util::bin())
        .args(["record", "--protocol", &short(dir.path()), "--realtime", "--live"])
        .arg(format!("rerun+http://127.0.0.1:{port}/proxy"))
        .arg("--out")
        .arg(&log)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    drop(viewer);
    let o = rec.wait_with_output().unwrap();
    assert_code(&o, 0);
    assert!(stderr(&o).contains("went away"), "{}", stderr(&o));
    let info = stdout(&cannula(dir.path(), &["info", log.to_str().unwrap()]));
    assert_eq!(count(&info, "/cannula/joints/commanded"), 501, "{info}");
}
