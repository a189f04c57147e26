//! NDI's own C library (PyPI `ndicapi`, module `ndicapy`) as the host of
//! `cannula emulate aurora`: it follows NDI's documented start-up, reads PHINF
//! 0021 at NDI's offsets and polls BX and TX with its own getters. Our
//! emulator and our driver could share a misreading of the Combined API; a
//! client that is not ours cannot share it.

use crate::bench::emulate;
use crate::util::{assert_code, cannula, run_py, stderr, tempdir};

fn client(link: &str, polls: usize) -> serde_json::Value {
    serde_json::from_str(&run_py("ndi_client.py", &[link, &polls.to_string()])).expect("ndi_client.py prints JSON")
}

/// Frame numbers of a list of polls, as ndicapy read them.
fn frames(polls: &serde_json::Value) -> Vec<i64> {
    polls
        .as_array()
        .expect("polls")
        .iter()
        .map(|p| p["frame"].as_i64().unwrap_or(-1))
        .collect()
}

#[test]
fn ndis_library_reads_the_emulated_aurora() {
    let dir = tempdir();
    let emu = emulate(dir.path(), "aurora", &[]);
    let link = emu.aurora.clone().expect("aurora path");
    let v = client(&link, 30);
    assert_eq!(v["errors"], serde_json::json!([]), "{v}");
    assert_eq!(v["bad_crc"], 0, "{v}");
    assert_eq!(v["init"], "OKAY");
    // PHINF 0021 at NDI's offsets: ports 01 and 02 of an Aurora, wired, enabled.
    let tools = v["tools"].as_array().expect("tools");
    assert_eq!(tools.len(), 2, "{v}");
    for (t, port) in tools.iter().zip(["01", "02"]) {
        assert_eq!(t["reply"].as_str().map(str::len), Some(47), "{t}");
        assert_eq!(t["port"], port, "{t}");
        assert_eq!(t["channel"], "00", "{t}");
        assert_eq!(t["system_type"], "1", "{t}");
        assert_eq!(t["wired"], "0", "{t}");
        assert_eq!(t["manufacturer"], "NDI", "{t}");
        // Occupied, initialized and enabled.
        assert_eq!(t["port_status"], "31", "{t}");
    }
    // BX and TX, parsed by ndicapy's own getters: frame numbers advance.
    for kind in ["bx", "tx"] {
        let f = frames(&v[kind]);
        assert_eq!(f.len(), 30);
        assert!(f.windows(2).all(|w| w[1] > w[0]), "{kind} frames do not advance: {f:?}");
    }
    // T_ref⁻¹·T_tip from ndicapy's BX transforms (quaternion arithmetic in
    // Python), where both tools were seen (the twin misses a few frames).
    let rel: Vec<[f64; 3]> = v["bx"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|p| {
            let a = p["tip_in_reference_mm"].as_array()?;
            Some([0, 1, 2].map(|i| a[i].as_f64().unwrap_or(f64::NAN)))
        })
        .collect();
    assert!(rel.len() >= 20, "{} of 30 polls saw both tools", rel.len());
    let mean = |i: usize| rel.iter().map(|p| p[i]).sum::<f64>() / rel.len() as f64;
    let theirs = [mean(0), mean(1), mean(2)];
    drop(emu);

    // Our driver against the same emulated device (same seed, the robot at
    // home), selecting the tools by serial number as ndicapy read them: the
    // tip in the reference it logs is the one NDI's library computed.
    let emu = emulate(dir.path(), "aurora", &[]);
    let link = emu.aurora.clone().expect("aurora path");
    let serial = |i: usize| tools[i]["serial_number"].as_str().unwrap().to_owned();
    let log = dir.path().join("ours.mcap");
    let url = format!("aurora:{link}?reference=serial:{}&tip=serial:{}", serial(0), serial(1));
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            "fk-distal",
            "--tracker",
            &url,
            "--duration",
            "2",
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    assert!(stderr(&o).contains(&format!("serial {}", serial(1))), "{}", stderr(&o));
    let data = cannula_analyzer::read_log(&log, &Default::default()).expect("our log reads");
    assert!(data.reference_from_tip.len() > 40);
    let n = data.reference_from_tip.len() as f64;
    let ours: Vec<f64> = (0..3)
        .map(|i| {
            data.reference_from_tip
                .iter()
                .map(|p| p.translation.vector[i])
                .sum::<f64>()
                / n
                * 1e3
        })
        .collect();
    for i in 0..3 {
        assert!(
            (ours[i] - theirs[i]).abs() < 0.2,
            "axis {i}: ours {ours:?} mm, ndicapy's {theirs:?} mm"
        );
    }
}

#[test]
fn ndis_library_sees_the_emulators_faults() {
    let dir = tempdir();
    let emu = emulate(
        dir.path(),
        "aurora",
        &[
            "--fault",
            "aurora:crc@0.3+0.4",
            "--fault",
            "aurora:missing-tool@1.2+0.5",
        ],
    );
    let v = client(emu.aurora.as_deref().expect("aurora path"), 70);
    assert_eq!(v["errors"], serde_json::json!([]), "{v}");
    // Corrupted replies are refused by NDI's own CRC check.
    assert!(v["bad_crc"].as_u64().unwrap_or(0) > 0, "no bad CRC seen: {v}");
    // The missing tool is MISSING in ndicapy's BX reading, and comes back.
    let tip_states: Vec<bool> = v["bx"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["tools"]["0B"]["transform"].is_array())
        .collect();
    let first_missing = tip_states.iter().position(|ok| !ok).expect("the tip went missing");
    assert!(
        tip_states[first_missing..].iter().any(|ok| *ok),
        "the tip never came back"
    );
    assert!(tip_states[..first_missing].iter().filter(|ok| **ok).count() > 3);
    // Frame numbers never go back, also across the faults.
    let f: Vec<i64> = frames(&v["bx"]).into_iter().filter(|&x| x >= 0).collect();
    assert!(f.windows(2).all(|w| w[1] >= w[0]), "{f:?}");
}
