//! What a scene may cost ([`SceneLimits`], the coordinate and index ranges) and where its
//! file references are read from ([`Resolver`] and the resolvers lensfit ships).

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Size limits a scene must respect, checked before anything is built for it: each
/// bounds what a stage of the render allocates (pixels the frame, triangles the
/// tessellation and the z-buffer's geometry, texels the environment maps). The CLI uses
/// [`SceneLimits::default`]; a service sets tighter ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SceneLimits {
    /// Largest `width × height`.
    pub max_pixels: u64,
    /// Largest `spp`.
    pub max_spp: u32,
    /// Largest `width × height × spp`.
    pub max_samples: u64,
    /// Most objects.
    pub max_objects: usize,
    /// Most triangles over all meshes and the tessellations of the spheres and lenses
    /// (at [`crate::render::DEFAULT_TESSELLATION`]: a thick, narrow lens takes many rim
    /// bands).
    pub max_triangles: usize,
    /// Largest face resolution of a cube map: a generated one (`grid`, `scene`) or a
    /// given face; an equirectangular image may be 4 times as wide and twice as tall.
    pub max_env_resolution: u32,
    /// Most texels of all the environment maps a render builds (the background, a
    /// `scene` map per glass object, an equirectangular image's filtering cube), mip
    /// levels included.
    pub max_env_texels: u64,
    /// Largest `max_depth`.
    pub max_depth: u32,
    /// Largest `max_domains` of a mesh's lens domains.
    pub max_domains: usize,
}

impl Default for SceneLimits {
    /// Limits for the command line, each keeping its stage within about a gigabyte:
    /// 8192 × 4096 pixels, 4096 spp, 2³⁴ samples, 4096 objects, 2²² triangles, 2048²
    /// cube faces, 2²⁶ environment texels, depth 64, 1024 lens domains per mesh.
    fn default() -> Self {
        SceneLimits {
            max_pixels: 8192 * 4096,
            max_spp: 4096,
            max_samples: 1 << 34,
            max_objects: 4096,
            max_triangles: 1 << 22,
            max_env_resolution: 2048,
            max_env_texels: 1 << 26,
            max_depth: 64,
            max_domains: 1024,
        }
    }
}

/// The largest magnitude of a scene coordinate or length: beyond it, the distances and
/// products the renderer forms (the near plane, the camera's extent) could overflow.
pub const MAX_COORDINATE: f64 = 1e15;

/// The range of a glass's index of refraction.
pub const IOR_RANGE: (f64, f64) = (0.01, 100.0);

/// Turns a file reference found in a scene into bytes.
///
/// Implemented for closures `Fn(&str) -> Result<Vec<u8>>`, so a caller can decide what a
/// path means:
///
/// ```
/// use lensfit::render::scene::{Resolver, RefuseFiles};
/// let refuse = RefuseFiles;
/// assert!(refuse.resolve("/etc/passwd").is_err());
/// let fixed = |path: &str| -> lensfit::Result<Vec<u8>> { Ok(path.as_bytes().to_vec()) };
/// assert_eq!(&*fixed.resolve("ab").unwrap(), b"ab");
/// ```
pub trait Resolver {
    /// The bytes of the file `path` names.
    fn resolve(&self, path: &str) -> Result<FileBytes>;
}

impl<F: Fn(&str) -> Result<Vec<u8>>> Resolver for F {
    fn resolve(&self, path: &str) -> Result<FileBytes> {
        self(path).map(FileBytes::from)
    }
}

/// The bytes of a file a [`Resolver`] found: a buffer it read, or bytes held by something
/// else for as long as this value lives (the CLI hands back OBJ files memory-mapped, so
/// that a mesh is parsed without being copied first). Dereferences to `[u8]`.
///
/// ```
/// use lensfit::render::scene::FileBytes;
/// let read = FileBytes::from(b"v 0 0 0".to_vec());
/// let held = FileBytes::held(b"v 0 0 0");
/// assert_eq!(&*read, &*held);
/// assert_eq!(held.into_vec(), b"v 0 0 0");
/// ```
pub struct FileBytes(Repr);

enum Repr {
    Owned(Vec<u8>),
    Held(Box<dyn AsRef<[u8]>>),
}

impl FileBytes {
    /// Bytes that `owner` holds (a memory map, a shared buffer), kept until this value is
    /// dropped.
    pub fn held(owner: impl AsRef<[u8]> + 'static) -> FileBytes {
        FileBytes(Repr::Held(Box::new(owner)))
    }

    /// The bytes as a buffer of their own: the buffer itself when they were read, a copy
    /// when they are held elsewhere.
    pub fn into_vec(self) -> Vec<u8> {
        match self.0 {
            Repr::Owned(v) => v,
            Repr::Held(owner) => (*owner).as_ref().to_vec(),
        }
    }
}

impl From<Vec<u8>> for FileBytes {
    fn from(bytes: Vec<u8>) -> FileBytes {
        FileBytes(Repr::Owned(bytes))
    }
}

impl std::ops::Deref for FileBytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        match &self.0 {
            Repr::Owned(v) => v,
            Repr::Held(owner) => (**owner).as_ref(),
        }
    }
}

impl std::fmt::Debug for FileBytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let how = match self.0 {
            Repr::Owned(_) => "read",
            Repr::Held(_) => "held",
        };
        write!(f, "FileBytes({} bytes, {how})", self.len())
    }
}

/// A resolver that refuses every path with [`Error::FileRefused`]: what a service passes.
#[derive(Clone, Copy, Debug, Default)]
pub struct RefuseFiles;

impl Resolver for RefuseFiles {
    fn resolve(&self, path: &str) -> Result<FileBytes> {
        Err(Error::FileRefused {
            path: path.to_owned(),
        })
    }
}

/// A resolver that reads files relative to a folder (absolute paths as given): what
/// [`Scene::load_path`](super::Scene::load_path) passes, rooted at the scene file's folder. Besides the read of the
/// scene file itself ([`Scene::load_path_with`](super::Scene::load_path_with)), this is the only place in the scene
/// module that touches the file system.
#[derive(Clone, Debug)]
pub struct DirResolver {
    base: PathBuf,
}

impl DirResolver {
    /// Resolves relative paths against `base`.
    pub fn new(base: impl Into<PathBuf>) -> DirResolver {
        DirResolver { base: base.into() }
    }

    /// Resolves the paths in the scene file `scene` against its folder.
    pub fn for_scene(scene: &Path) -> DirResolver {
        DirResolver::new(scene.parent().unwrap_or_else(|| Path::new(".")))
    }

    /// The file `path` names: `path` under the base folder, or `path` itself when absolute.
    pub fn file(&self, path: &str) -> PathBuf {
        self.base.join(path)
    }
}

impl Resolver for DirResolver {
    /// Reads the regular file `path` names, at most [`crate::files::DEFAULT_MAX_BYTES`]
    /// (see [`crate::files::read_regular`]).
    fn resolve(&self, path: &str) -> Result<FileBytes> {
        crate::files::read_regular(&self.file(path), crate::files::DEFAULT_MAX_BYTES)
            .map(FileBytes::from)
    }
}
