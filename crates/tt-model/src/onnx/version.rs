//! The release of the ONNX Runtime library this process runs its sessions on, as that library
//! reports it (`OrtApiBase::GetVersionString`).
//!
//! `ort` (load-dynamic) keeps its library handle private and exposes only the `OrtApi` table,
//! which has no version call; the version lives in `OrtApiBase`, returned by the library's
//! exported `OrtGetApiBase`. So the library is found from inside: `dladdr` names the object that
//! holds one of `ort`'s own `OrtApi` functions, `dlopen` of that name returns the already loaded
//! object (no second copy is read from disk), and `dlsym` finds `OrtGetApiBase` in it. A check
//! that this `OrtApiBase` hands out the very `OrtApi` table `ort` uses guards the lookup.

use crate::ModelError;

/// The loaded ONNX Runtime's own version string, e.g. `"1.31.1"`.
///
/// Loads the runtime the way `ort` does (`ORT_DYLIB_PATH`) if no session has loaded it yet.
/// Errors when it cannot be loaded or does not answer.
pub fn runtime_version() -> Result<String, ModelError> {
    let api = std::panic::catch_unwind(ort::api).map_err(|_| {
        ModelError::Runtime("the ONNX Runtime library could not be loaded (ORT_DYLIB_PATH)".into())
    })?;
    loaded::version(api)
}

#[cfg(unix)]
mod loaded {
    use crate::ModelError;
    use ort::sys::{OrtApi, OrtApiBase, ORT_API_VERSION};
    use std::ffi::{c_char, c_int, c_void, CStr};

    /// `Dl_info` of `<dlfcn.h>`.
    #[repr(C)]
    struct DlInfo {
        dli_fname: *const c_char,
        dli_fbase: *mut c_void,
        dli_sname: *const c_char,
        dli_saddr: *mut c_void,
    }

    /// `RTLD_LAZY`, 1 on every Unix libc.
    const RTLD_LAZY: c_int = 1;

    extern "C" {
        fn dladdr(addr: *const c_void, info: *mut DlInfo) -> c_int;
        fn dlopen(filename: *const c_char, flags: c_int) -> *mut c_void;
        fn dlsym(handle: *mut c_void, symbol: *const c_char) -> *mut c_void;
        fn dlclose(handle: *mut c_void) -> c_int;
    }

    type GetApiBase = unsafe extern "C" fn() -> *const OrtApiBase;

    fn runtime(reason: impl Into<String>) -> ModelError {
        ModelError::Runtime(reason.into())
    }

    /// `GetVersionString` of the library that holds `api`.
    pub(super) fn version(api: &'static OrtApi) -> Result<String, ModelError> {
        let inside = api.GetBuildInfoString as *const c_void;
        let mut info = DlInfo {
            dli_fname: std::ptr::null(),
            dli_fbase: std::ptr::null_mut(),
            dli_sname: std::ptr::null(),
            dli_saddr: std::ptr::null_mut(),
        };
        // SAFETY: `inside` is a function of the loaded runtime; dladdr only fills `info`.
        if unsafe { dladdr(inside, &mut info) } == 0 || info.dli_fname.is_null() {
            return Err(runtime(
                "dladdr found no library holding ONNX Runtime's OrtApi",
            ));
        }
        // SAFETY: `dli_fname` names an object that is loaded, so dlopen returns it (its
        // reference count raised) without running any new initialisers; closed below.
        let handle = unsafe { dlopen(info.dli_fname, RTLD_LAZY) };
        if handle.is_null() {
            return Err(runtime("dlopen of the loaded ONNX Runtime library failed"));
        }
        // SAFETY: `handle` is valid until the dlclose below.
        let result = unsafe { version_in(handle, api) };
        // SAFETY: balances the dlopen above; `ort` still holds its own reference.
        unsafe { dlclose(handle) };
        result
    }

    /// # Safety
    /// `handle` must be a live handle of the ONNX Runtime library.
    unsafe fn version_in(handle: *mut c_void, api: &'static OrtApi) -> Result<String, ModelError> {
        let sym = dlsym(handle, c"OrtGetApiBase".as_ptr());
        if sym.is_null() {
            return Err(runtime(
                "the loaded ONNX Runtime library exports no OrtGetApiBase",
            ));
        }
        // SAFETY: `OrtGetApiBase` has this signature in the C API (onnxruntime_c_api.h).
        let get_base: GetApiBase = std::mem::transmute::<*mut c_void, GetApiBase>(sym);
        let base = get_base();
        if base.is_null() {
            return Err(runtime("OrtGetApiBase returned null"));
        }
        let same_api = ((*base).GetApi)(ORT_API_VERSION);
        if !std::ptr::eq(same_api, api) {
            return Err(runtime(
                "the OrtApiBase found is not the one of the runtime ort uses",
            ));
        }
        let version = ((*base).GetVersionString)();
        if version.is_null() {
            return Err(runtime("GetVersionString returned null"));
        }
        CStr::from_ptr(version)
            .to_str()
            .map(str::to_string)
            .map_err(|_| runtime("GetVersionString returned a string that is not UTF-8"))
    }
}

#[cfg(not(unix))]
mod loaded {
    use crate::ModelError;

    pub(super) fn version(_: &'static ort::sys::OrtApi) -> Result<String, ModelError> {
        Err(ModelError::Runtime(
            "runtime_version finds the loaded library with dladdr, which needs Unix".into(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::runtime_version;

    /// The `onnxruntime==` pin of models/requirements.txt: the wheel whose library
    /// `ORT_DYLIB_PATH` names (scripts/setup.sh).
    fn pinned_wheel() -> String {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/requirements.txt");
        let text = std::fs::read_to_string(path).expect("models/requirements.txt");
        text.lines()
            .find_map(|l| l.trim().strip_prefix("onnxruntime=="))
            .expect("an onnxruntime== pin")
            .trim()
            .to_string()
    }

    #[test]
    fn loaded_runtime_reports_the_pinned_wheel() {
        // Compared against: the pinned wheel's release (models/requirements.txt), independent
        // of the library's file name and of its build string.
        let pin = pinned_wheel();
        assert_eq!(pin, "1.31.1");
        assert_eq!(runtime_version().expect("runtime version"), pin);
    }
}
