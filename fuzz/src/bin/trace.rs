//! Fuzz target `trace`: see [`lensfit_fuzz::trace_lines`].

fn main() {
    afl::fuzz!(|data: &[u8]| {
        lensfit_fuzz::trace_lines(data);
    });
}
