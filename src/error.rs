//! The library's one error type.
//!
//! Every bad input gets a variant that names what was wrong; nothing in the
//! library panics on user data. The HTTP layer maps variants to status codes
//! through [`Error::class`].

use std::path::PathBuf;

/// Everything that can go wrong in lensfit's library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // --- input files and bytes -------------------------------------------------------------
    /// Reading a file failed.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file that could not be read.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A file or byte buffer could not be parsed in the format it claims.
    #[error("cannot parse {format}: {message}")]
    Parse {
        /// The format being parsed (`OBJ`, `glTF`, `PLY`, `JSON`, …).
        format: &'static str,
        /// What the parser said.
        message: String,
    },
    /// A path names something other than a regular file: a folder, a FIFO, a socket or a
    /// device (reading it could block or never end).
    #[error("cannot read {path}: it is {kind}, not a regular file")]
    NotAFile {
        /// The path.
        path: PathBuf,
        /// What it names (`a FIFO`, `a device`, …).
        kind: &'static str,
    },
    /// The format could not be recognised from the extension or the bytes.
    #[error("unsupported format: {0}")]
    UnsupportedFormat(String),
    /// A file refers to another file lensfit may not read: an external glTF buffer in
    /// bytes given without a folder (uploads), or a URI that leaves the file's folder.
    #[error("external reference refused: {0}")]
    ExternalReference(String),
    /// An image (an environment map face, an equirectangular map) could not be
    /// decoded, or its shape does not fit its use (non-square or mismatched cube
    /// faces, zero size).
    #[error("{what}: {message}")]
    Image {
        /// Which image (`face px`, `equirect`, …).
        what: String,
        /// What is wrong with it.
        message: String,
    },

    // --- mesh validation ---------------------------------------------------------------------
    /// The mesh has no vertices.
    #[error("mesh is empty: it has no vertices")]
    EmptyMesh,
    /// The mesh has vertices but no triangles (or none that survive validation).
    #[error("mesh has no triangles{0}")]
    NoTriangles(&'static str),
    /// A vertex coordinate is NaN or infinite.
    #[error("vertex {index} has a non-finite coordinate ({value})")]
    NonFiniteVertex {
        /// Index of the offending vertex.
        index: usize,
        /// The non-finite value found.
        value: f64,
    },
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle {triangle} refers to vertex {index}, but the mesh has {count} vertices")]
    IndexOutOfRange {
        /// Index of the offending triangle.
        triangle: usize,
        /// The vertex index it names.
        index: u64,
        /// How many vertices the mesh has.
        count: usize,
    },
    /// The mesh is larger than a configured limit.
    #[error("too large: {what} is {got}, the limit is {limit}")]
    TooLarge {
        /// What was counted (`triangles`, `vertices`, `pixels`, …).
        what: &'static str,
        /// The count found.
        got: u64,
        /// The configured limit.
        limit: u64,
    },

    // --- fitting ---------------------------------------------------------------------------------
    /// The geometry is valid but cannot be approximated as a lens
    /// (coplanar, collinear, identical points, no thickness, …).
    #[error("cannot fit a lens: {0}")]
    Unfittable(String),
    /// An iterative solver stopped before converging.
    #[error("{solver} did not converge in {iterations} iterations")]
    NoConvergence {
        /// Which solver.
        solver: &'static str,
        /// Iterations spent.
        iterations: usize,
    },

    // --- parameters ------------------------------------------------------------------------------
    /// A parameter is out of its valid range.
    #[error("invalid {name}: {message}")]
    InvalidParameter {
        /// The parameter's name as the user spells it (`ior`, `tolerance`, …).
        name: &'static str,
        /// What is wrong with it.
        message: String,
    },

    // --- scenes ----------------------------------------------------------------------------------
    /// A field of a scene description is missing, out of range or inconsistent.
    #[error("invalid scene field {field}: {message}")]
    Scene {
        /// The field's path as the user spells it (`camera.fov_y_deg`, `objects[2].shape.sphere.radius`).
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// A file or embedded resource named by a scene field could not be used.
    #[error("scene field {field}: {source}")]
    SceneResource {
        /// The field that names the resource.
        field: String,
        /// Why it could not be used.
        source: Box<Error>,
    },
    /// A scene names a file where file references are not accepted (e.g. over HTTP).
    #[error("file references are not accepted here (got {path:?}); embed the data instead")]
    FileRefused {
        /// The path the scene named.
        path: String,
    },

    // --- running ---------------------------------------------------------------------------------
    /// Work stopped before it finished because its deadline passed or its caller
    /// cancelled it (what stopped it is the message).
    #[error("stopped before finishing: {0}")]
    Interrupted(&'static str),
    /// A chart could not be drawn (`lensfit trade`'s PNGs): a bug, not bad input.
    #[error("cannot draw the chart: {0}")]
    Chart(String),
}

/// Coarse classes of [`Error`], for mapping to exit codes ([`Error::exit_code`]) and HTTP
/// status codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorClass {
    /// The request could not be read or parsed (HTTP 400).
    Malformed,
    /// The request is too large (HTTP 413).
    TooLarge,
    /// The format is not one lensfit reads (HTTP 415).
    Unsupported,
    /// The request is well formed but cannot be served (HTTP 422).
    Unprocessable,
    /// Something failed on the server's side (HTTP 500).
    Internal,
    /// The work was stopped by its deadline or its caller; it may succeed later (HTTP 503).
    Unavailable,
}

impl Error {
    /// The class of this error.
    pub fn class(&self) -> ErrorClass {
        match self {
            Error::Io { .. } => ErrorClass::Internal,
            Error::Parse { .. }
            | Error::NotAFile { .. }
            | Error::Image { .. }
            | Error::InvalidParameter { .. }
            | Error::NonFiniteVertex { .. }
            | Error::IndexOutOfRange { .. } => ErrorClass::Malformed,
            Error::UnsupportedFormat(_) => ErrorClass::Unsupported,
            Error::TooLarge { .. } => ErrorClass::TooLarge,
            Error::Scene { .. } | Error::FileRefused { .. } => ErrorClass::Malformed,
            Error::SceneResource { source, .. } => source.class(),
            Error::EmptyMesh
            | Error::NoTriangles(_)
            | Error::ExternalReference(_)
            | Error::Unfittable(_)
            | Error::NoConvergence { .. } => ErrorClass::Unprocessable,
            Error::Interrupted(_) => ErrorClass::Unavailable,
            Error::Chart(_) => ErrorClass::Internal,
        }
    }

    /// The command line's exit status for this error: 74 when a file could not be read
    /// (`EX_IOERR`), otherwise by class: 65 malformed or unsupported input
    /// (`EX_DATAERR`), 66 valid but unfittable, 67 over a limit, 69 stopped by a deadline
    /// (`EX_UNAVAILABLE`), 70 a bug (`EX_SOFTWARE`).
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Io { .. } => return 74,
            Error::SceneResource { source, .. } => return source.exit_code(),
            _ => {}
        }
        match self.class() {
            ErrorClass::Malformed | ErrorClass::Unsupported => 65,
            ErrorClass::Unprocessable => 66,
            ErrorClass::TooLarge => 67,
            ErrorClass::Unavailable => 69,
            ErrorClass::Internal => 70,
        }
    }

    /// What an [`Error::TooLarge`] counted (its `what`), looked for through a scene's
    /// resource: the limit a caller may name the setting of.
    ///
    /// ```
    /// use lensfit::Error;
    /// let e = Error::TooLarge { what: "pixels", got: 9, limit: 4 };
    /// let wrapped = Error::SceneResource { field: "camera".into(), source: Box::new(e) };
    /// assert_eq!(wrapped.limit_exceeded(), Some("pixels"));
    /// assert_eq!(Error::EmptyMesh.limit_exceeded(), None);
    /// ```
    pub fn limit_exceeded(&self) -> Option<&'static str> {
        match self {
            Error::TooLarge { what, .. } => Some(what),
            Error::SceneResource { source, .. } => source.limit_exceeded(),
            _ => None,
        }
    }

    /// Shorthand for [`Error::InvalidParameter`].
    pub fn invalid(name: &'static str, message: impl Into<String>) -> Self {
        Error::InvalidParameter {
            name,
            message: message.into(),
        }
    }
}

/// The library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
