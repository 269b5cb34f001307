//! steerplant's FMI face: the EPAS (mechanics + controller, 1 ms tick) and the reduced chassis as
//! FMI 2.0 and 3.0 Co-Simulation FMUs.
//!
//! One shared library (`libio_fmi.so`, this crate's cdylib) serves both models and both FMI
//! versions: the instantiation token (GUID) of a modelDescription.xml names the model and the
//! version. The models are rt-core's Jacobi steppers ([`model`]); nothing FMI-specific enters
//! rt-core. The rlib side writes the .fmu archives ([`package::export`]) for
//! `steerplant fmu export`.
//!
//! Robustness: every entry point catches panics, accepts only instance and FMU-state pointers it
//! handed out, checks array pointers, value references, types, the call order and NaN inputs,
//! and answers a bad call with an error status and a message through the importer's logger.

pub mod description;
mod docs;
mod ffi;
pub mod fmi2;
pub mod fmi3;
pub mod import;
pub mod instance;
pub mod layout;
pub mod model;
pub mod package;
pub mod params;
pub mod units;

pub use layout::FmiVersion;

/// The instantiation token of a model (0 EPAS, 1 chassis) in an FMI version (2 or 3), copied
/// NUL-terminated into `buf` (`len` bytes); returns the token's length, or -1 for unknown
/// arguments. Not an FMI function: the exporter asks the library it packs, so a library from
/// another build than the exporter's is refused at export, not at a user's instantiation.
///
/// # Safety
/// `buf` must be writable for `len` bytes (or null with `len` 0).
#[no_mangle]
pub unsafe extern "C" fn steerplant_fmi_token(
    kind: i32,
    version: i32,
    buf: *mut u8,
    len: usize,
) -> i64 {
    let kind = match kind {
        0 => ModelKind::Epas,
        1 => ModelKind::Chassis,
        _ => return -1,
    };
    let version = match version {
        2 => FmiVersion::V2,
        3 => FmiVersion::V3,
        _ => return -1,
    };
    let result = std::panic::catch_unwind(|| {
        let token = layout::Layout::get(kind, version).token().as_bytes();
        if !buf.is_null() && len > token.len() {
            // SAFETY: `buf` holds `len` > token.len() bytes (the caller's contract).
            unsafe {
                std::ptr::copy_nonoverlapping(token.as_ptr(), buf, token.len());
                *buf.add(token.len()) = 0;
            }
        }
        token.len() as i64
    });
    result.unwrap_or(-1)
}
pub use model::ModelKind;
