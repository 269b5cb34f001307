//! The FMU's shared library: dlopen and the FMI 2.0 / 3.0 co-simulation functions the chassis
//! slot calls, resolved once at load (a missing symbol is refused by name).

use crate::layout::FmiVersion;
use std::ffi::{c_char, c_void, CString};
use std::path::Path;

type Ptr = *mut c_void;

/// fmi2CallbackFunctions (the FMU may keep the pointer: it lives as long as the instance).
#[repr(C)]
pub struct Fmi2Callbacks {
    pub logger: Ptr,
    pub allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> Ptr>,
    pub free_memory: Option<unsafe extern "C" fn(Ptr)>,
    pub step_finished: Ptr,
    pub component_environment: Ptr,
}

pub type Fmi2Instantiate = unsafe extern "C" fn(
    *const c_char,
    i32,
    *const c_char,
    *const c_char,
    *const Fmi2Callbacks,
    i32,
    i32,
) -> Ptr;
pub type Fmi2Setup = unsafe extern "C" fn(Ptr, i32, f64, f64, i32, f64) -> i32;
pub type Fmi2Call = unsafe extern "C" fn(Ptr) -> i32;
pub type Fmi2SetReal = unsafe extern "C" fn(Ptr, *const u32, usize, *const f64) -> i32;
pub type Fmi2GetReal = unsafe extern "C" fn(Ptr, *const u32, usize, *mut f64) -> i32;
pub type Fmi2DoStep = unsafe extern "C" fn(Ptr, f64, f64, i32) -> i32;
pub type Fmi2Free = unsafe extern "C" fn(Ptr);

pub type Fmi3Log = unsafe extern "C" fn(Ptr, i32, *const c_char, *const c_char);
pub type Fmi3Instantiate = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_char,
    bool,
    bool,
    bool,
    bool,
    *const u32,
    usize,
    Ptr,
    Option<Fmi3Log>,
    Ptr,
) -> Ptr;
pub type Fmi3EnterInit = unsafe extern "C" fn(Ptr, bool, f64, f64, bool, f64) -> i32;
pub type Fmi3Call = unsafe extern "C" fn(Ptr) -> i32;
pub type Fmi3SetF64 = unsafe extern "C" fn(Ptr, *const u32, usize, *const f64, usize) -> i32;
pub type Fmi3GetF64 = unsafe extern "C" fn(Ptr, *const u32, usize, *mut f64, usize) -> i32;
pub type Fmi3DoStep =
    unsafe extern "C" fn(Ptr, f64, f64, bool, *mut bool, *mut bool, *mut bool, *mut f64) -> i32;
pub type Fmi3Free = unsafe extern "C" fn(Ptr);

pub struct Fmi2 {
    pub instantiate: Fmi2Instantiate,
    pub setup_experiment: Fmi2Setup,
    pub enter_initialization: Fmi2Call,
    pub exit_initialization: Fmi2Call,
    pub set_real: Fmi2SetReal,
    pub get_real: Fmi2GetReal,
    pub do_step: Fmi2DoStep,
    pub reset: Fmi2Call,
    pub terminate: Fmi2Call,
    pub free_instance: Fmi2Free,
}

pub struct Fmi3 {
    pub instantiate: Fmi3Instantiate,
    pub enter_initialization: Fmi3EnterInit,
    pub exit_initialization: Fmi3Call,
    pub set_f64: Fmi3SetF64,
    pub get_f64: Fmi3GetF64,
    pub do_step: Fmi3DoStep,
    pub reset: Fmi3Call,
    pub terminate: Fmi3Call,
    pub free_instance: Fmi3Free,
}

pub enum Api {
    V2(Fmi2),
    V3(Fmi3),
}

/// A loaded FMU library; unloaded on drop.
pub struct Library {
    handle: Ptr,
    pub api: Api,
}

// SAFETY: the handle is only used to dlclose; FMI functions are called from one thread at a
// time (the owner's), which FMI permits.
unsafe impl Send for Library {}

fn dl_error() -> String {
    // SAFETY: dlerror returns a NUL-terminated string or null.
    let e = unsafe { libc::dlerror() };
    if e.is_null() {
        "unknown error".into()
    } else {
        // SAFETY: non-null, NUL-terminated.
        unsafe { std::ffi::CStr::from_ptr(e) }
            .to_string_lossy()
            .into_owned()
    }
}

impl Library {
    /// Loads `path` and resolves the functions of `version`, prefixed with `fmi2`/`fmi3`.
    pub fn load(path: &Path, version: FmiVersion) -> Result<Self, String> {
        let c_path = CString::new(path.as_os_str().as_encoded_bytes())
            .map_err(|_| format!("{}: path contains NUL", path.display()))?;
        // SAFETY: a valid C string; RTLD_LOCAL keeps the FMU's symbols out of ours.
        let handle = unsafe { libc::dlopen(c_path.as_ptr(), libc::RTLD_NOW | libc::RTLD_LOCAL) };
        if handle.is_null() {
            return Err(format!("cannot load {}: {}", path.display(), dl_error()));
        }
        let sym = |name: &str| -> Result<Ptr, String> {
            let c = CString::new(name).expect("symbol names have no NUL");
            // SAFETY: a live handle and a valid C string.
            let p = unsafe { libc::dlsym(handle, c.as_ptr()) };
            if p.is_null() {
                Err(format!(
                    "{} does not export `{name}` (not an FMI {} co-simulation binary?)",
                    path.display(),
                    match version {
                        FmiVersion::V2 => "2.0",
                        FmiVersion::V3 => "3.0",
                    }
                ))
            } else {
                Ok(p)
            }
        };
        // SAFETY (all transmutes): each symbol is the FMI function of that name, whose C
        // signature the type spells out (fmi2Functions.h / fmi3Functions.h).
        let api = unsafe {
            (|| -> Result<Api, String> {
                Ok(match version {
                    FmiVersion::V2 => Api::V2(Fmi2 {
                        instantiate: std::mem::transmute::<Ptr, Fmi2Instantiate>(sym(
                            "fmi2Instantiate",
                        )?),
                        setup_experiment: std::mem::transmute::<Ptr, Fmi2Setup>(sym(
                            "fmi2SetupExperiment",
                        )?),
                        enter_initialization: std::mem::transmute::<Ptr, Fmi2Call>(sym(
                            "fmi2EnterInitializationMode",
                        )?),
                        exit_initialization: std::mem::transmute::<Ptr, Fmi2Call>(sym(
                            "fmi2ExitInitializationMode",
                        )?),
                        set_real: std::mem::transmute::<Ptr, Fmi2SetReal>(sym("fmi2SetReal")?),
                        get_real: std::mem::transmute::<Ptr, Fmi2GetReal>(sym("fmi2GetReal")?),
                        do_step: std::mem::transmute::<Ptr, Fmi2DoStep>(sym("fmi2DoStep")?),
                        reset: std::mem::transmute::<Ptr, Fmi2Call>(sym("fmi2Reset")?),
                        terminate: std::mem::transmute::<Ptr, Fmi2Call>(sym("fmi2Terminate")?),
                        free_instance: std::mem::transmute::<Ptr, Fmi2Free>(sym(
                            "fmi2FreeInstance",
                        )?),
                    }),
                    FmiVersion::V3 => Api::V3(Fmi3 {
                        instantiate: std::mem::transmute::<Ptr, Fmi3Instantiate>(sym(
                            "fmi3InstantiateCoSimulation",
                        )?),
                        enter_initialization: std::mem::transmute::<Ptr, Fmi3EnterInit>(sym(
                            "fmi3EnterInitializationMode",
                        )?),
                        exit_initialization: std::mem::transmute::<Ptr, Fmi3Call>(sym(
                            "fmi3ExitInitializationMode",
                        )?),
                        set_f64: std::mem::transmute::<Ptr, Fmi3SetF64>(sym("fmi3SetFloat64")?),
                        get_f64: std::mem::transmute::<Ptr, Fmi3GetF64>(sym("fmi3GetFloat64")?),
                        do_step: std::mem::transmute::<Ptr, Fmi3DoStep>(sym("fmi3DoStep")?),
                        reset: std::mem::transmute::<Ptr, Fmi3Call>(sym("fmi3Reset")?),
                        terminate: std::mem::transmute::<Ptr, Fmi3Call>(sym("fmi3Terminate")?),
                        free_instance: std::mem::transmute::<Ptr, Fmi3Free>(sym(
                            "fmi3FreeInstance",
                        )?),
                    }),
                })
            })()
        };
        match api {
            Ok(api) => Ok(Library { handle, api }),
            Err(e) => {
                // SAFETY: the handle came from dlopen and nothing of it is in use.
                unsafe { libc::dlclose(handle) };
                Err(e)
            }
        }
    }
}

impl Drop for Library {
    fn drop(&mut self) {
        // SAFETY: the handle came from dlopen; every instance was freed before (the owner
        // drops the instance first).
        unsafe { libc::dlclose(self.handle) };
    }
}
