//! Fuzz target `ply`: see [`lensfit_fuzz::ply`].

fn main() {
    afl::fuzz!(|data: &[u8]| {
        lensfit_fuzz::ply(data);
    });
}
