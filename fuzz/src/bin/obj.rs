//! Fuzz target `obj`: see [`lensfit_fuzz::obj`].

fn main() {
    afl::fuzz!(|data: &[u8]| {
        lensfit_fuzz::obj(data);
    });
}
