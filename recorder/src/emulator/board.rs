//! The emulated encoder board's loop: the line protocol over TCP or a pty,
//! with its faults (unplug, stall, garbage, bad checksums, NAK).

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use cannula_devices::board::{BoardMessage, MAX_LINE};
use cannula_devices::emulate::BoardPeer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// A connection to the board: TCP or the pty master.
trait BoardLink: Read + Write {}
impl BoardLink for TcpStream {}
impl BoardLink for serialport::TTYPort {}

pub(super) fn board_loop(
    sim: &Mutex<Sim>,
    listen: &BoardListen,
    motors: usize,
    options: &EmulatorOptions,
    stop: &AtomicBool,
    ready: &std::sync::mpsc::Sender<Result<String, EmulatorError>>,
) {
    let faults = &options.faults;
    let mut clock = FaultClock::default();
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0xB0B0);
    let t0 = Instant::now();
    // The listening socket or the pty; recreated after an unplug.
    let mut listener: Option<TcpListener> = None;
    let mut pty: Option<Pty> = None;
    let mut tcp_addr = String::new();
    match open_board(listen, &mut listener, &mut pty, "") {
        Ok(where_) => {
            let shown = if matches!(listen, BoardListen::Tcp(_)) {
                tcp_addr = where_.clone();
                format!("tcp:{where_}")
            } else {
                where_
            };
            let _ = ready.send(Ok(shown));
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    }
    let mut peer = BoardPeer::new(motors);
    let mut conn: Option<TcpStream> = None;
    let mut line = Vec::new();
    let mut buf = [0u8; 2048];
    let mut next_sample = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if let Some(f) = clock.active(faults, FaultDevice::Board, FaultKind::Unplug) {
            let until = clock.started.map_or(Instant::now(), |s| {
                s + Duration::from_secs_f64(f.start_s + f.duration_s)
            });
            unplug_board(&mut conn, &mut listener, &mut pty, listen, until, stop);
            peer = BoardPeer::new(motors);
            line.clear();
            if open_board(listen, &mut listener, &mut pty, &tcp_addr).is_err() {
                return;
            }
            continue;
        }
        if let Some(l) = &listener
            && let Ok((s, _)) = l.accept()
        {
            let _ = s.set_nonblocking(false);
            let _ = s.set_read_timeout(Some(Duration::from_millis(2)));
            let _ = s.set_nodelay(true);
            conn = Some(s);
            peer = BoardPeer::new(motors);
        }
        let is_tcp = conn.is_some();
        let link: Option<&mut dyn BoardLink> = match (&mut conn, &mut pty) {
            (Some(c), _) => Some(c),
            (None, Some(p)) => Some(&mut p.master),
            _ => None,
        };
        let Some(link) = link else {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        };
        let stalled = clock.active(faults, FaultDevice::Board, FaultKind::Stall).is_some();
        let (n, mut closed) = read_some(link, &mut buf, is_tcp);
        let mut out = Vec::new();
        board_replies(
            &buf[..n],
            &mut line,
            &mut peer,
            sim,
            &mut clock,
            faults,
            stalled,
            &mut out,
        );
        if peer.streaming && take_due(&mut next_sample, peer.rate_hz) && !stalled {
            let mut s = lock(sim);
            s.advance();
            let counts = s.plant.counts();
            drop(s);
            let t_us = t0.elapsed().as_micros() as u64;
            out.extend_from_slice(&BoardMessage::Enc { t_us, counts }.to_line());
        }
        if !out.is_empty() && !board_send(link, &mut out, &clock, faults, &mut rng) {
            closed = is_tcp;
        }
        if closed {
            conn = None;
            peer = BoardPeer::new(motors);
        }
    }
}

/// Listens where `listen` says (on `addr` once the first bind chose it):
/// the TCP listener or a new pty; returns where, for a client.
fn open_board(
    listen: &BoardListen,
    listener: &mut Option<TcpListener>,
    pty: &mut Option<Pty>,
    addr: &str,
) -> Result<String, EmulatorError> {
    match listen {
        BoardListen::Tcp(a) => {
            let l = TcpListener::bind(if addr.is_empty() { a.as_str() } else { addr })
                .map_err(|e| setup(&format!("listening on {a}"), e))?;
            l.set_nonblocking(true).map_err(|e| setup("listener", e))?;
            let local = l.local_addr().map_err(|e| setup("listener", e))?.to_string();
            *listener = Some(l);
            Ok(local)
        }
        BoardListen::Pty(link) => {
            let p = open_pty(link.as_deref())?;
            let path = p.path.clone();
            *pty = Some(p);
            Ok(path)
        }
    }
}

/// What the host sent since the last read (none within the link's
/// timeout), and whether a TCP client has gone.
fn read_some(link: &mut dyn BoardLink, buf: &mut [u8], is_tcp: bool) -> (usize, bool) {
    match link.read(buf) {
        Ok(0) if is_tcp => (0, true),
        Ok(n) => (n, false),
        Err(e) if matches!(e.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock) => (0, false),
        Err(_) => {
            std::thread::sleep(Duration::from_millis(2));
            (0, is_tcp)
        }
    }
}

/// Whether an encoder sample is due at `rate_hz`, moving `next` on by a
/// period: on schedule, not from now, so that late loops do not lower the
/// rate (after more than five periods late, from now).
fn take_due(next: &mut Instant, rate_hz: u32) -> bool {
    let now = Instant::now();
    if now < *next {
        return false;
    }
    let period = Duration::from_secs_f64(1.0 / rate_hz.max(1) as f64);
    *next = if now > *next + period * 5 {
        now + period
    } else {
        *next + period
    };
    true
}

/// The board's link gone until `until`: the connection dropped, nothing
/// listening, the pty and its link removed.
fn unplug_board(
    conn: &mut Option<TcpStream>,
    listener: &mut Option<TcpListener>,
    pty: &mut Option<Pty>,
    listen: &BoardListen,
    until: Instant,
    stop: &AtomicBool,
) {
    if let Some(c) = conn.take() {
        let _ = c.shutdown(std::net::Shutdown::Both);
    }
    *listener = None;
    if let (Some(p), BoardListen::Pty(Some(l))) = (pty.take(), listen) {
        drop(p);
        let _ = std::fs::remove_file(l);
    }
    while Instant::now() < until && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Writes the board's replies, with the garbage and bad checksums of the
/// faults active now; `false` when the link would not take them.
fn board_send(
    link: &mut dyn BoardLink,
    out: &mut [u8],
    clock: &FaultClock,
    faults: &[Fault],
    rng: &mut ChaCha8Rng,
) -> bool {
    if clock.active(faults, FaultDevice::Board, FaultKind::Garbage).is_some() {
        let junk: Vec<u8> = (0..24).map(|_| rng.random_range(b' '..=b'~')).chain([b'\n']).collect();
        let _ = link.write_all(&junk);
    }
    if clock.active(faults, FaultDevice::Board, FaultKind::Crc).is_some()
        && let Some(star) = out.iter().rposition(|&b| b == b'*')
    {
        out[star + 1] = if out[star + 1] == b'0' { b'1' } else { b'0' };
    }
    link.write_all(out).is_ok()
}

/// The board's replies to `bytes`, gathered into whole lines in `line`: each
/// line through the peer unless the board is stalled, and during a NAK fault
/// every setpoint refused and not applied.
#[allow(clippy::too_many_arguments)]
fn board_replies(
    bytes: &[u8],
    line: &mut Vec<u8>,
    peer: &mut BoardPeer,
    sim: &Mutex<Sim>,
    clock: &mut FaultClock,
    faults: &[Fault],
    stalled: bool,
    out: &mut Vec<u8>,
) {
    for &b in bytes {
        if line.len() <= MAX_LINE {
            line.push(b);
        }
        if b != b'\n' {
            continue;
        }
        let refusing = clock.active(faults, FaultDevice::Board, FaultKind::Nak).is_some();
        if refusing
            && let Ok(cannula_devices::board::HostMessage::Set { seq, .. }) =
                cannula_devices::board::HostMessage::parse(line)
        {
            out.extend_from_slice(&cannula_devices::board::frame(&format!(
                "NAK {seq} fault: refusing setpoints"
            )));
            line.clear();
            continue;
        }
        if !stalled {
            let action = peer.handle(line);
            if let Some(sp) = action.setpoints {
                let mut s = lock(sim);
                for (i, c) in sp.iter().enumerate() {
                    s.plant.set_target_counts(i, *c);
                }
            }
            out.extend_from_slice(&action.reply);
            if peer.streaming && clock.started.is_none() {
                clock.started = Some(Instant::now());
            }
        }
        line.clear();
    }
}
