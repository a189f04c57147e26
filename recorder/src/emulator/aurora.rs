//! The emulated Aurora's loop: the Combined API over a pty, with its faults.

use std::io::{Read, Write};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use cannula_devices::aurora::protocol::TrackingReply;
use cannula_devices::emulate::AuroraPeer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

pub(super) fn aurora_loop(
    sim: &Mutex<Sim>,
    link: Option<&Path>,
    options: &EmulatorOptions,
    stop: &AtomicBool,
    ready: &std::sync::mpsc::Sender<Result<String, EmulatorError>>,
) {
    let mut pty = match open_pty(link) {
        Ok(p) => p,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _ = ready.send(Ok(pty.path.clone()));
    let mut peer = AuroraPeer::new(vec![tool(1, options.seed), tool(2, options.seed)]);
    let (ref_handle, tip_handle) = (peer.handle_of_port(1), peer.handle_of_port(2));
    let mut clock = FaultClock::default();
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0xA0A0);
    let faults = &options.faults;
    let mut line = Vec::new();
    let mut buf = [0u8; 1024];
    while !stop.load(Ordering::Relaxed) {
        if let Some(f) = clock.active(faults, FaultDevice::Aurora, FaultKind::Unplug) {
            drop(pty);
            if let Some(l) = link {
                let _ = std::fs::remove_file(l);
            }
            let until = clock.started.map_or(Instant::now(), |s| {
                s + Duration::from_secs_f64(f.start_s + f.duration_s)
            });
            while Instant::now() < until && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(10));
            }
            // Plugged back in: a fresh device, at 9600 baud, not tracking.
            peer.reset();
            line.clear();
            pty = match open_pty(link) {
                Ok(p) => p,
                Err(_) => return,
            };
            continue;
        }
        let n = match pty.master.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                0
            }
        };
        for &b in &buf[..n] {
            if b != b'\r' {
                if line.len() < 512 {
                    line.push(b);
                }
                continue;
            }
            let stalled = clock.active(faults, FaultDevice::Aurora, FaultKind::Stall).is_some();
            if stalled {
                line.clear();
                continue;
            }
            let missing = clock
                .active(faults, FaultDevice::Aurora, FaultKind::MissingTool)
                .is_some();
            let mut frame_source = |handles: &[u8]| tracking_reply(sim, handles, missing, (ref_handle, tip_handle));
            let mut reply = peer.reply(&line, &mut frame_source);
            line.clear();
            if peer.tracking() && clock.started.is_none() {
                clock.started = Some(Instant::now());
            }
            if clock.active(faults, FaultDevice::Aurora, FaultKind::Crc).is_some() {
                break_crc(&mut reply);
            }
            if clock.active(faults, FaultDevice::Aurora, FaultKind::Garbage).is_some() {
                let junk: Vec<u8> = (0..16).map(|_| rng.random::<u8>()).collect();
                let _ = pty.master.write_all(&junk);
            }
            let _ = pty.master.write_all(&reply);
        }
    }
}

/// The twin's latest frame as the Aurora reports it for `handles`: the
/// reference and the tip tool (`(reference, tip)` handles), any other
/// handle missing.
fn tracking_reply(
    sim: &Mutex<Sim>,
    handles: &[u8],
    tip_missing: bool,
    tools: (Option<u8>, Option<u8>),
) -> TrackingReply {
    let (ref_handle, tip_handle) = tools;
    let mut s = lock(sim);
    s.advance();
    s.plant.tip_missing = tip_missing;
    let Some(f) = s.latest else {
        return TrackingReply {
            tools: Vec::new(),
            system_status: 0,
        };
    };
    let tools = handles
        .iter()
        .map(|&h| {
            if Some(h) == ref_handle {
                reading(h, &f.reference, f.frame_number)
            } else if Some(h) == tip_handle {
                reading(h, &f.tip, f.frame_number)
            } else {
                ToolReading {
                    handle: h,
                    state: ToolState::Missing,
                    port_status: 0x31,
                    frame_number: f.frame_number,
                }
            }
        })
        .collect();
    TrackingReply {
        tools,
        system_status: 0,
    }
}

/// Flips a bit of a reply's CRC: the last byte of a binary reply, the last
/// hex digit of a text one.
fn break_crc(reply: &mut [u8]) {
    let Some(last) = reply.len().checked_sub(1) else {
        return;
    };
    let at = if reply[last] == b'\r' {
        last.saturating_sub(1)
    } else {
        last
    };
    reply[at] = if reply[at] == b'0' {
        b'1'
    } else if reply[at].is_ascii_hexdigit() {
        b'0'
    } else {
        reply[at] ^ 1
    };
}
