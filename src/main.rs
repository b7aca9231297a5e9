//! The `brittlestar` command line: parse, set up tracing, call the library.

fn main() {
    eprintln!("brittlestar: nothing runs yet; the daemon lands with issue 6");
    std::process::exit(2);
}
