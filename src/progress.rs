//! The progress bar of the commands that go through many logs.

use std::io::IsTerminal;

/// A progress bar on standard error for `len` logs, when there are several
/// and a person is watching.
pub fn progress_bar(wanted: bool, len: usize, doing: &str) -> Option<indicatif::ProgressBar> {
    (wanted && len > 1 && std::io::stderr().is_terminal()).then(|| {
        let bar = indicatif::ProgressBar::new(len as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(&format!(
                "{{spinner}} {doing} [{{bar:40}}] {{pos}}/{{len}} logs, {{eta}} left"
            ))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar
    })
}
