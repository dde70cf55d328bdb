//! Fuzz target `fit`: see [`lensfit_fuzz::fit`].

fn main() {
    afl::fuzz!(|data: &[u8]| {
        lensfit_fuzz::fit(data);
    });
}
