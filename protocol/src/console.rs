//! Lines for the person at the terminal. They are written so that a closed standard output or
//! error ends the output quietly instead of panicking, as coreutils and ripgrep do: `bpa run … |
//! head`, or a `tee` that Ctrl-C took down with the run. A lost line never changes what a run
//! does or the status it exits with. Every process writes its terminal lines through
//! [`outln!`](crate::outln) and [`errln!`](crate::errln), never `println!` or `eprintln!`.

use std::fmt;
use std::io::Write;

/// Writes one line to standard output; a closed or failing stdout is ignored.
pub fn out(line: fmt::Arguments) {
    let mut stdout = std::io::stdout().lock();
    let _ = writeln!(stdout, "{line}").and_then(|()| stdout.flush());
}

/// Writes one line to standard error; a closed or failing stderr is ignored.
pub fn err(line: fmt::Arguments) {
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

/// `println!` that never panics on a closed stdout ([`out`]).
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::console::out(format_args!($($arg)*))
    };
}

/// `eprintln!` that never panics on a closed stderr ([`err`]).
#[macro_export]
macro_rules! errln {
    ($($arg:tt)*) => {
        $crate::console::err(format_args!($($arg)*))
    };
}
