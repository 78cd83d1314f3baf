//! Progress bars for long work (TD training, evaluation over tasks, basis uploads), drawn on stderr with an
//! ETA, and hidden when stderr is not a terminal (pipes, files, tests) so that logs stay clean.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// A progress bar over `len` units of work, labelled `what`; hidden unless stderr is a terminal.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    styled(
        len,
        what,
        "{prefix:>8} [{bar:32}] {pos}/{len} {msg} ({elapsed}, ETA {eta})",
    )
}

/// A progress bar over `len` bytes sent, with the rate in bytes/s; hidden as [`bar`] is.
pub fn bytes_bar(len: u64, what: &str) -> ProgressBar {
    styled(
        len,
        what,
        "{prefix:>8} [{bar:32}] {bytes}/{total_bytes} {bytes_per_sec} ({elapsed}, ETA {eta})",
    )
}

fn styled(len: u64, what: &str, template: &str) -> ProgressBar {
    let target = if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    };
    let style = ProgressStyle::with_template(template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    let bar = ProgressBar::with_draw_target(Some(len), target).with_style(style);
    bar.set_prefix(what.to_string());
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_the_work_done() {
        let b = bar(10, "train");
        b.set_position(4);
        b.inc(2);
        assert_eq!((b.position(), b.length()), (6, Some(10)));
        b.finish_and_clear();
        assert!(b.is_finished());
    }

    #[test]
    fn the_byte_bar_counts_bytes() {
        let b = bytes_bar(1000, "upload");
        b.inc(128);
        assert_eq!((b.position(), b.length()), (128, Some(1000)));
        b.abandon();
        assert!(b.is_finished());
    }
}
