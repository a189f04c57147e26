//! Keyed UDP commands: who may command the bench over a network.
//!
//! A keyed stream (`udp:HOST:PORT?key=FILE`) takes a datagram only when it is
//! one JSON line with an integer `"seq"`, then one space and `hmac=` with the
//! 64 lower-case hex digits of HMAC-SHA256 of the JSON's bytes under the key, and its
//! `seq` is above the last one taken. Anything else is dropped, counted, and
//! never moves a joint. Without a key, a stream may listen on a loopback
//! address only.
//!
//! The key file holds at least 32 bytes as hex (whitespace ignored) and must
//! not be readable by others, as ssh requires of a private key.

use std::net::ToSocketAddrs;
use std::path::{Path, PathBuf};

use hmac::{Hmac, Mac};
use sha2::Sha256;

type HmacSha256 = Hmac<Sha256>;

/// The shortest key taken, bytes.
pub const MIN_KEY_BYTES: usize = 32;

/// A shared secret, read from its file. Its bytes are never printed.
#[derive(Clone)]
pub struct Key {
    bytes: Vec<u8>,
    /// Where it was read from.
    pub path: PathBuf,
}

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Key({}, {} bytes)", self.path.display(), self.bytes.len())
    }
}

impl Key {
    /// Reads a key file: hex, at least [`MIN_KEY_BYTES`] bytes, readable by
    /// its owner only.
    pub fn from_file(path: &Path) -> Result<Key, String> {
        let shown = path.display();
        let meta = std::fs::metadata(path).map_err(|e| format!("key file {shown}: {e}"))?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = meta.permissions().mode() & 0o777;
            if mode & 0o077 != 0 {
                return Err(format!(
                    "key file {shown} can be read by others (mode {mode:03o}); a key anyone can read keeps no one out: chmod 600 {shown}"
                ));
            }
        }
        let text = std::fs::read_to_string(path).map_err(|e| format!("key file {shown}: {e}"))?;
        let bytes = from_hex(&text.split_whitespace().collect::<String>())
            .ok_or_else(|| format!("key file {shown}: not hex (the key is written as hex digits)"))?;
        if bytes.len() < MIN_KEY_BYTES {
            return Err(format!(
                "key file {shown}: {} bytes; a key needs at least {MIN_KEY_BYTES} (64 hex digits)",
                bytes.len()
            ));
        }
        Ok(Key {
            bytes,
            path: path.to_owned(),
        })
    }

    /// A key from bytes (tests, and `cannula send --new-key`).
    pub fn from_bytes(bytes: Vec<u8>, path: PathBuf) -> Result<Key, String> {
        if bytes.len() < MIN_KEY_BYTES {
            return Err(format!("a key needs at least {MIN_KEY_BYTES} bytes"));
        }
        Ok(Key { bytes, path })
    }

    /// The key as hex, for writing a new key file.
    pub fn to_hex(&self) -> String {
        to_hex(&self.bytes)
    }

    fn mac(&self) -> HmacSha256 {
        // HMAC takes a key of any length.
        HmacSha256::new_from_slice(&self.bytes).unwrap_or_else(|_| unreachable!("HMAC takes any key length"))
    }

    /// `json` signed: `JSON hmac=HEX`.
    pub fn sign(&self, json: &str) -> String {
        let mut mac = self.mac();
        mac.update(json.as_bytes());
        format!("{json} hmac={}", to_hex(&mac.finalize().into_bytes()))
    }

    /// The JSON of a signed datagram whose MAC is right, and its `seq`.
    pub fn verify<'a>(&self, datagram: &'a [u8]) -> Result<(&'a str, i64), Drop> {
        let text = std::str::from_utf8(datagram).map_err(|_| Drop::Malformed)?;
        let text = text.strip_suffix('\n').unwrap_or(text);
        let text = text.strip_suffix('\r').unwrap_or(text);
        let (json, tag) = text.rsplit_once(" hmac=").ok_or(Drop::NoMac)?;
        // Lower-case only, as it is written: one datagram, one spelling.
        if tag.len() != 64 || !tag.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
            return Err(Drop::BadMac);
        }
        let tag = from_hex(tag).ok_or(Drop::BadMac)?;
        let mut mac = self.mac();
        mac.update(json.as_bytes());
        mac.verify_slice(&tag).map_err(|_| Drop::BadMac)?;
        let v: serde_json::Value = serde_json::from_str(json).map_err(|_| Drop::Malformed)?;
        let seq = v.get("seq").and_then(serde_json::Value::as_i64).ok_or(Drop::NoSeq)?;
        Ok((json, seq))
    }
}

/// Why a datagram of a keyed stream was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drop {
    NoMac,
    BadMac,
    NoSeq,
    /// Its `seq` is not above the last one taken: a replay, or out of order.
    Replayed,
    Malformed,
}

impl Drop {
    pub fn reason(self) -> &'static str {
        match self {
            Drop::NoMac => "no hmac",
            Drop::BadMac => "wrong hmac",
            Drop::NoSeq => "no integer seq",
            Drop::Replayed => "seq not above the last taken",
            Drop::Malformed => "not a JSON line",
        }
    }
}

/// Where a UDP command stream listens, and its key.
#[derive(Debug, Clone)]
pub struct UdpSource {
    /// `HOST:PORT` (port 0: any free port, printed when bound).
    pub addr: String,
    pub key: Option<Key>,
}

/// `HOST:PORT[?key=FILE]`, the part after `udp:`. Without a key, HOST must be
/// a loopback address: anyone who can reach the port could move the robot.
pub fn parse_udp_url(rest: &str) -> Result<UdpSource, String> {
    let (addr, key) = match rest.split_once('?') {
        None => (rest, None),
        Some((addr, query)) => {
            let mut key = None;
            for kv in query.split('&').filter(|kv| !kv.is_empty()) {
                match kv.split_once('=') {
                    Some(("key", file)) if !file.is_empty() => key = Some(Key::from_file(Path::new(file))?),
                    _ => return Err(format!("udp:{rest}: unknown option `{kv}` (key=FILE)")),
                }
            }
            (addr, key)
        }
    };
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| format!("udp:{rest}: expected udp:HOST:PORT[?key=FILE]"))?;
    port.parse::<u16>()
        .map_err(|_| format!("udp:{rest}: port `{port}` is not a number from 0 to 65535"))?;
    if key.is_none() {
        let resolved: Vec<std::net::SocketAddr> = addr
            .to_socket_addrs()
            .map_err(|e| format!("udp:{addr}: cannot resolve {host}: {e}"))?
            .collect();
        if resolved.is_empty() || resolved.iter().any(|a| !a.ip().is_loopback()) {
            return Err(format!(
                "udp:{addr}: without a key, commands are taken only on a loopback address (127.0.0.1), since anyone who can reach {host} could move the robot; to teleoperate over a network give a key: udp:{addr}?key=FILE (a file of at least 64 hex digits, chmod 600), and sign each datagram with it (docs/real-bench.md, *Teleoperating over a network*)"
            ));
        }
    }
    Ok(UdpSource {
        addr: addr.to_owned(),
        key,
    })
}

fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn from_hex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) || !s.is_ascii() {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key() -> Key {
        Key::from_bytes((0..32).collect(), PathBuf::from("test.key")).unwrap()
    }

    #[test]
    fn the_mac_is_rfc_4231s_hmac_sha256() {
        // RFC 4231 test case 2: key "Jefe", data "what do ya want for nothing?".
        // (The length rule is the file's, not HMAC's: build the MAC directly.)
        let mut mac = HmacSha256::new_from_slice(b"Jefe").unwrap();
        mac.update(b"what do ya want for nothing?");
        assert_eq!(
            to_hex(&mac.finalize().into_bytes()),
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
    }

    #[test]
    fn a_signed_datagram_verifies_and_any_change_is_dropped() {
        let k = key();
        let d = k.sign(r#"{"seq": 7, "arm1/distal": 0.5}"#);
        assert_eq!(k.verify(d.as_bytes()).unwrap().1, 7);
        assert!(k.verify(format!("{d}\n").as_bytes()).is_ok());
        // Every single flipped bit of the datagram is caught.
        let bytes = d.as_bytes();
        for i in 0..bytes.len() {
            for bit in 0..8 {
                let mut b = bytes.to_vec();
                b[i] ^= 1 << bit;
                assert!(k.verify(&b).is_err(), "bit {bit} of byte {i} flipped passed");
            }
        }
        let other = Key::from_bytes(vec![9; 32], PathBuf::from("other.key")).unwrap();
        assert_eq!(other.verify(d.as_bytes()), Err(Drop::BadMac));
        assert_eq!(k.verify(br#"{"seq": 7}"#), Err(Drop::NoMac));
        assert_eq!(k.verify(k.sign(r#"{"distal": 1}"#).as_bytes()), Err(Drop::NoSeq));
    }

    #[test]
    fn key_files_must_be_hex_long_enough_and_private() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("k");
        std::fs::write(&p, format!("{}\n", "ab".repeat(32))).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
            let e = Key::from_file(&p).unwrap_err();
            assert!(e.contains("mode 644") && e.contains("chmod 600"), "{e}");
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        Key::from_file(&p).unwrap();
        std::fs::write(&p, "ab".repeat(31)).unwrap();
        assert!(Key::from_file(&p).unwrap_err().contains("at least 32"));
        std::fs::write(&p, "zz".repeat(32)).unwrap();
        assert!(Key::from_file(&p).unwrap_err().contains("not hex"));
    }

    #[test]
    fn an_unkeyed_stream_listens_on_loopback_only() {
        assert!(parse_udp_url("127.0.0.1:9000").is_ok());
        assert!(parse_udp_url("localhost:0").is_ok());
        let e = parse_udp_url("0.0.0.0:9000").unwrap_err();
        assert!(e.contains("loopback") && e.contains("?key=FILE"), "{e}");
        assert!(parse_udp_url("127.0.0.1:x").unwrap_err().contains("port"));
        assert!(
            parse_udp_url("127.0.0.1:9000?colour=red")
                .unwrap_err()
                .contains("unknown option")
        );
    }
}
