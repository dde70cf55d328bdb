//! Fuzz target `gltf`: see [`lensfit_fuzz::gltf`].

fn main() {
    afl::fuzz!(|data: &[u8]| {
        lensfit_fuzz::gltf(data);
    });
}
