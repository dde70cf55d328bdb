//! Fuzz target `scene`: see [`lensfit_fuzz::scene`].

fn main() {
    afl::fuzz!(|data: &[u8]| {
        lensfit_fuzz::scene(data);
    });
}
