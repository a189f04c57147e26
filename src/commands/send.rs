//! `cannula send`: one signed command to a keyed UDP command stream, as a lab's
//! teleoperation program would send it: the JSON with a rising `seq`, then
//! ` hmac=` and HMAC-SHA256 of the JSON under the shared key.

use std::path::PathBuf;

use anyhow::Context;
use cannula_recorder::bench::keyed::Key;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where `record` listens: HOST:PORT.
    #[arg(long, required_unless_present = "new_key")]
    to: Option<String>,
    /// The key file (hex, at least 64 digits, chmod 600), the one `record` was given.
    #[arg(long, required_unless_present = "new_key")]
    key: Option<PathBuf>,
    /// The datagram's seq (default: microseconds since the Unix epoch, so that
    /// each send is above the last). A seq not above the last one the recorder
    /// took is dropped as a replay.
    #[arg(long)]
    seq: Option<i64>,
    /// Print the signed datagram on stdout as well.
    #[arg(long)]
    print: bool,
    /// Write a new random 32-byte key to FILE (mode 600) and exit.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["to", "key", "json"])]
    new_key: Option<PathBuf>,
    /// The command, JSON: {"arm1/distal": 0.5} (SI) or {"tip_mm": [x, y, z]}.
    #[arg(required_unless_present = "new_key")]
    json: Option<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(path) = &args.new_key {
        return new_key(path);
    }
    let (Some(to), Some(key), Some(json)) = (&args.to, &args.key, &args.json) else {
        anyhow::bail!("give --to HOST:PORT --key FILE and the JSON command");
    };
    let key = Key::from_file(key).map_err(anyhow::Error::msg)?;
    let mut value: serde_json::Value =
        serde_json::from_str(json).with_context(|| format!("the command is not JSON: {json}"))?;
    let obj = value
        .as_object_mut()
        .context("the command must be a JSON object, like {\"arm1/distal\": 0.5}")?;
    let seq = match args.seq {
        Some(s) => s,
        None => std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_micros().min(i64::MAX as u128) as i64),
    };
    obj.insert("seq".into(), seq.into());
    let datagram = key.sign(&serde_json::to_string(&value)?);
    let socket = std::net::UdpSocket::bind(if to.starts_with('[') { "[::]:0" } else { "0.0.0.0:0" })
        .context("opening a UDP socket")?;
    socket
        .send_to(datagram.as_bytes(), to)
        .with_context(|| format!("sending to {to}"))?;
    if args.print {
        println!("{datagram}");
    }
    Ok(())
}

/// A new key from the system's randomness, written readable by its owner only.
fn new_key(path: &std::path::Path) -> anyhow::Result<()> {
    use std::io::{Read, Write};
    let mut bytes = vec![0u8; 32];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("reading /dev/urandom")?;
    let key = Key::from_bytes(bytes, path.to_owned()).map_err(anyhow::Error::msg)?;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut f = options
        .open(path)
        .with_context(|| format!("creating {} (it must not exist yet)", path.display()))?;
    writeln!(f, "{}", key.to_hex()).with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "wrote a new key to {}; give the same file to record (udp:HOST:PORT?key={}) and to the sender",
        path.display(),
        path.display()
    );
    Ok(())
}
