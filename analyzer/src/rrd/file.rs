//! An `.rrd` file being written: the recording goes to a new file beside
//! the one asked for, which takes its name only once it is whole.
//!
//! Two reasons. A replay that fails half way leaves whatever the path held
//! before (the last good replay), not half a file. And a file that is
//! replaced is never truncated or renamed over in place: on ext4 either one
//! (`auto_da_alloc`, see ext4(5)) makes the kernel write the new file's
//! blocks out as it is closed, which cost a 20-minute replay a tenth of its
//! time when it overwrote the replay before it.

use std::path::{Path, PathBuf};

use super::rerun::{RecordingStream, RecordingStreamBuilder};
use super::{RrdError, err};

/// A recording streamed to a file; [`RrdFile::finish`] puts it in place.
/// Dropped unfinished, it removes what it wrote.
#[derive(Debug)]
pub(crate) struct RrdFile {
    /// Dropped first (the fields' order): its writer thread closes the file
    /// before `partial` removes it.
    rec: RecordingStream,
    partial: Partial,
    path: PathBuf,
}

/// The file written, when it is not the path asked for; removed when
/// dropped unless taken.
#[derive(Debug)]
struct Partial(Option<PathBuf>);

impl Drop for Partial {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            std::fs::remove_file(p).ok();
        }
    }
}

impl RrdFile {
    /// Starts a recording of application `app` for `path`. Anything that is
    /// not a regular file (a FIFO, `/dev/stdout`, a symbolic link) is written
    /// to directly, as it is.
    pub(crate) fn create(path: &Path, app: &'static str) -> Result<RrdFile, RrdError> {
        let direct = std::fs::symlink_metadata(path).is_ok_and(|m| !m.file_type().is_file());
        let partial = Partial((!direct).then(|| partial_path(path)));
        let rec = RecordingStreamBuilder::new(app)
            .save(partial.0.as_deref().unwrap_or(path))
            .map_err(|e| err(path)(e.to_string()))?;
        Ok(RrdFile {
            rec,
            partial,
            path: path.to_owned(),
        })
    }

    pub(crate) fn rec(&self) -> &RecordingStream {
        &self.rec
    }

    /// The path asked for (which errors name), not the partial file's.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Waits for everything sent to be written, closes the file (its
    /// footer is written then) and gives it the path asked for.
    pub(crate) fn finish(self) -> Result<(), RrdError> {
        let RrdFile { rec, mut partial, path } = self;
        let e = err(&path);
        let flushed = rec.flush_blocking();
        // The last handle: dropping it joins the file's writer thread, which
        // closes the file (before `partial` can remove it, on an error).
        drop(rec);
        flushed.map_err(|x| e(x.to_string()))?;
        let Some(written) = partial.0.take() else {
            return Ok(());
        };
        // Removed first, not renamed over (see the module's note).
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(x) if x.kind() == std::io::ErrorKind::NotFound => {}
            Err(x) => {
                return Err(e(format!(
                    "cannot replace it ({x}); the new replay is in {}",
                    written.display()
                )));
            }
        }
        std::fs::rename(&written, &path).map_err(|x| e(format!("cannot move {} to it: {x}", written.display())))
    }
}

/// `DIR/NAME.PID.partial` beside `DIR/NAME`.
fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(format!(".{}.partial", std::process::id()));
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cannula-rrdfile-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_finished_file_replaces_the_old_one_and_an_unfinished_one_leaves_it() {
        let d = dir("replace");
        let path = d.join("out.rrd");
        std::fs::write(&path, b"the replay before").unwrap();

        let unfinished = RrdFile::create(&path, "test").unwrap();
        unfinished
            .rec()
            .log_static("x", &super::super::rerun::TextDocument::new("new"))
            .unwrap();
        drop(unfinished);
        assert_eq!(std::fs::read(&path).unwrap(), b"the replay before");
        let left: Vec<_> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("out.rrd")], "no partial file stays");

        let file = RrdFile::create(&path, "test").unwrap();
        file.rec()
            .log_static("x", &super::super::rerun::TextDocument::new("new"))
            .unwrap();
        file.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert!(
            bytes.starts_with(b"RRF2"),
            "an .rrd, not the old text: {:?}",
            &bytes[..4]
        );
        let left: Vec<_> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left.len(), 1, "{left:?}");
        std::fs::remove_dir_all(&d).ok();
    }

    #[cfg(unix)]
    #[test]
    fn a_symbolic_link_is_written_through_not_replaced() {
        let d = dir("link");
        let target = d.join("target.rrd");
        std::fs::write(&target, b"old").unwrap();
        let link = d.join("link.rrd");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let file = RrdFile::create(&link, "test").unwrap();
        file.rec()
            .log_static("x", &super::super::rerun::TextDocument::new("new"))
            .unwrap();
        file.finish().unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
        assert!(std::fs::read(&target).unwrap().starts_with(b"RRF2"));
        std::fs::remove_dir_all(&d).ok();
    }
}
