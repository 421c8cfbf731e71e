//! What to say when a machine has an NVIDIA GPU that Vulkan does not see, the commonest way a
//! GPU server (or a container on one) ends up with no adapter: the kernel driver is there, its
//! Vulkan part is not installed, not given to the container, or its manifest is where the loader
//! does not look.

use std::path::Path;

use super::adapter::AdapterReport;

/// The device nodes NVIDIA's kernel driver makes.
const NVIDIA_NODES: [&str; 2] = ["/dev/nvidiactl", "/dev/nvidia0"];

/// Where NVIDIA's Vulkan manifest is found: the loader's own folders, then the one NVIDIA's
/// container runtime mounts.
const NVIDIA_MANIFESTS: [&str; 4] = [
    "/usr/share/vulkan/icd.d/nvidia_icd.json",
    "/etc/vulkan/icd.d/nvidia_icd.json",
    "/usr/local/share/vulkan/icd.d/nvidia_icd.json",
    "/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json",
];

/// The manifest NVIDIA's container runtime mounts, in a folder the Vulkan loader does not
/// search.
const MOUNTED_MANIFEST: &str = NVIDIA_MANIFESTS[3];

/// The loader's variables that choose driver manifests.
const LOADER_VARIABLES: [&str; 3] = ["VK_DRIVER_FILES", "VK_ICD_FILENAMES", "VK_ADD_DRIVER_FILES"];

/// The manifest to give the Vulkan loader as `VK_ADD_DRIVER_FILES` (which adds it to those the
/// loader finds, from loader 1.3.234 on): NVIDIA's container runtime mounts it under
/// `/usr/local/nvidia`, where the loader does not look, so in such a container Vulkan would see
/// no NVIDIA GPU. Only when the NVIDIA device is there, no manifest is where the loader looks
/// and none of the loader's variables is set.
pub fn manifest_to_add() -> Option<&'static str> {
    let set = |name: &str| std::env::var_os(name).is_some_and(|v| !v.is_empty());
    let set: Vec<&str> = LOADER_VARIABLES.into_iter().filter(|v| set(v)).collect();
    to_add(|path| Path::new(path).exists(), &set)
}

/// [`manifest_to_add`] with the file system as `exists` and the loader variables that are `set`.
fn to_add(exists: impl Fn(&str) -> bool, set: &[&str]) -> Option<&'static str> {
    let searched = &NVIDIA_MANIFESTS[..3];
    let wanted = NVIDIA_NODES.into_iter().any(&exists)
        && exists(MOUNTED_MANIFEST)
        && !searched.iter().any(|p| exists(p))
        && set.is_empty();
    wanted.then_some(MOUNTED_MANIFEST)
}

/// A hint when this machine has an NVIDIA GPU but no NVIDIA adapter among `reports`.
pub fn nvidia_without_vulkan(reports: &[AdapterReport]) -> Option<String> {
    let variable = |name: &str| std::env::var(name).ok().filter(|s| !s.is_empty());
    let set = [variable("VK_DRIVER_FILES"), variable("VK_ADD_DRIVER_FILES")];
    hint(reports, |path| Path::new(path).exists(), set[0].as_deref(), set[1].as_deref())
}

/// [`nvidia_without_vulkan`] with the file system as `exists` and the loader's
/// `VK_DRIVER_FILES` and `VK_ADD_DRIVER_FILES`.
fn hint(
    reports: &[AdapterReport],
    exists: impl Fn(&str) -> bool,
    driver_files: Option<&str>,
    added: Option<&str>,
) -> Option<String> {
    let nvidia_seen = reports.iter().any(|r| !r.software && r.name.contains("NVIDIA"));
    let node = NVIDIA_NODES.into_iter().find(|&p| exists(p))?;
    if nvidia_seen {
        return None;
    }
    let manifest = NVIDIA_MANIFESTS.into_iter().find(|&p| exists(p));
    let fix = match (manifest, driver_files.or(added)) {
        (_, Some(files)) => format!(
            "the loader was given {files} (VK_DRIVER_FILES or VK_ADD_DRIVER_FILES): check that \
             it is NVIDIA's nvidia_icd.json and that the library it names (libGLX_nvidia, of the \
             kernel driver's version) loads"
        ),
        (Some(path), None) if path == MOUNTED_MANIFEST => format!(
            "its Vulkan manifest is at {path}, where the loader does not look: set \
             VK_DRIVER_FILES={path}"
        ),
        (Some(path), None) => format!(
            "its Vulkan manifest {path} is there but did not load: check that the NVIDIA Vulkan \
             library it names (libGLX_nvidia) is installed, of the kernel driver's version"
        ),
        (None, None) => "install the NVIDIA driver's Vulkan part (nvidia_icd.json and \
                         libGLX_nvidia, e.g. Debian's nvidia-vulkan-icd or Ubuntu's \
                         libnvidia-gl-<version>); in a container, give it the graphics \
                         capability (NVIDIA_DRIVER_CAPABILITIES=compute,graphics,utility), as \
                         the project's Dockerfile does"
            .to_string(),
    };
    Some(format!("this machine has an NVIDIA GPU ({node}) that Vulkan does not see: {fix}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn adapter(name: &str, software: bool) -> AdapterReport {
        AdapterReport {
            index: 0,
            name: name.into(),
            api: "Vulkan".into(),
            kind: if software { "Cpu" } else { "DiscreteGpu" }.into(),
            driver: String::new(),
            software,
            max_binding: 1 << 30,
            max_buffer: 1 << 30,
            max_workgroups: 65535,
            max_storage_buffers: 16,
            timestamps: true,
        }
    }

    #[test]
    fn an_nvidia_gpu_vulkan_does_not_see_gets_the_fix_for_its_case() {
        let lavapipe = [adapter("llvmpipe (LLVM 15)", true)];
        let only = |paths: Vec<&'static str>| move |p: &str| paths.contains(&p);
        // No NVIDIA device: nothing to say.
        assert_eq!(hint(&lavapipe, only(vec![]), None, None), None);
        // The GPU is seen: nothing to say.
        let h100 = [adapter("NVIDIA H100 80GB HBM3", false)];
        assert_eq!(hint(&h100, only(vec!["/dev/nvidiactl"]), None, None), None);
        // The container runtime's manifest, where the loader does not look.
        let mounted = "/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json";
        let text = hint(&lavapipe, only(vec!["/dev/nvidia0", mounted]), None, None).unwrap();
        assert!(text.contains("(/dev/nvidia0)"), "{text}");
        assert!(text.contains(&format!("VK_DRIVER_FILES={mounted}")), "{text}");
        // No manifest at all: install it, or give the container the graphics capability.
        let text = hint(&lavapipe, only(vec!["/dev/nvidiactl"]), None, None).unwrap();
        assert!(text.contains("NVIDIA_DRIVER_CAPABILITIES=compute,graphics,utility"), "{text}");
        // A manifest where the loader looks, which did not load.
        let text =
            hint(&[], only(vec!["/dev/nvidiactl", NVIDIA_MANIFESTS[0]]), None, None).unwrap();
        assert!(text.contains("did not load") && text.contains("libGLX_nvidia"), "{text}");
        // The user set VK_DRIVER_FILES already.
        let text =
            hint(&lavapipe, only(vec!["/dev/nvidiactl", mounted]), Some("/x.json"), None).unwrap();
        assert!(text.contains("was given /x.json"), "{text}");
        // The mounted manifest added at start-up (`manifest_to_add`), which did not load.
        let text = hint(&lavapipe, only(vec!["/dev/nvidiactl", mounted]), None, Some(mounted));
        assert!(text.unwrap().contains(&format!("was given {mounted}")));
    }

    #[test]
    fn the_mounted_manifest_is_added_only_where_the_loader_would_miss_it() {
        let mounted = MOUNTED_MANIFEST;
        let only = |paths: Vec<&'static str>| move |p: &str| paths.contains(&p);
        assert_eq!(to_add(only(vec!["/dev/nvidiactl", mounted]), &[]), Some(mounted));
        // No NVIDIA device, no mounted manifest, one the loader finds, or a variable set.
        assert_eq!(to_add(only(vec![mounted]), &[]), None);
        assert_eq!(to_add(only(vec!["/dev/nvidiactl"]), &[]), None);
        let found = NVIDIA_MANIFESTS[0];
        assert_eq!(to_add(only(vec!["/dev/nvidiactl", mounted, found]), &[]), None);
        assert_eq!(to_add(only(vec!["/dev/nvidiactl", mounted]), &["VK_ICD_FILENAMES"]), None);
    }
}
