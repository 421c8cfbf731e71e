//! Which adapter a job uses: the survey of what wgpu sees and the choice among it, kept apart
//! from device creation so the rules are plain functions with tests.

/// Environment variable naming the adapter to use by a part of its name (case-insensitive). It
/// is the only way to run on a software adapter such as Mesa's lavapipe (`llvmpipe`), which the
/// tests and CI do.
pub const ADAPTER_ENV: &str = "PHYSSPLAT_ADAPTER";

/// What an adapter is, as `physsplat devices` lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AdapterReport {
    /// Position in wgpu's enumeration.
    pub index: usize,
    pub name: String,
    /// `Vulkan`, `Metal`, `Dx12`.
    pub api: String,
    /// `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu`, `Other`.
    pub kind: String,
    pub driver: String,
    /// A CPU implementation (lavapipe, WARP, SwiftShader): used only when named.
    pub software: bool,
    /// The largest storage binding and buffer, workgroups per dispatch dimension, and storage
    /// buffers one kernel may bind.
    pub max_binding: u64,
    pub max_buffer: u64,
    pub max_workgroups: u32,
    pub max_storage_buffers: u32,
    /// Whether it writes timestamps between commands, which the per-kernel profiles of the
    /// benches and the device times in the stages' logs need.
    pub timestamps: bool,
}

impl AdapterReport {
    /// One line: name, API, kind and driver.
    pub fn describe(&self) -> String {
        let software = if self.software { ", software" } else { "" };
        format!("{} ({}, {}{software}, driver {})", self.name, self.api, self.kind, self.driver)
    }

    /// Higher is preferred when several adapters qualify: discrete over integrated over the rest.
    fn rank(&self) -> u8 {
        match self.kind.as_str() {
            "DiscreteGpu" => 3,
            "IntegratedGpu" => 2,
            "VirtualGpu" => 1,
            _ => 0,
        }
    }
}

/// What the caller asks of the choice.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct AdapterRequest {
    /// Part of the adapter's name ([`ADAPTER_ENV`]); software adapters qualify only through it.
    pub name: Option<String>,
    /// The N-th qualifying adapter in enumeration order (`--device N`); None: the preferred one.
    pub index: Option<usize>,
}

impl AdapterRequest {
    /// The request the environment makes: [`ADAPTER_ENV`] when set and not empty.
    pub fn from_env() -> Self {
        let name = std::env::var(ADAPTER_ENV).ok().filter(|s| !s.trim().is_empty());
        Self { name, index: None }
    }
}

/// Why no adapter was chosen, in words a user can act on.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NoAdapter {
    #[error(
        "no GPU adapter was found (is a Vulkan driver installed? `physsplat devices` lists what is seen)"
    )]
    None,
    #[error(
        "no hardware GPU was found; seen: {seen}. A software adapter is used only when named: \
         {ADAPTER_ENV}=llvmpipe"
    )]
    OnlySoftware { seen: String },
    #[error("{ADAPTER_ENV}={name} matches no adapter; seen: {seen}")]
    NoMatch { name: String, seen: String },
    #[error("--device {index}: there are only {count} usable adapters ({seen})")]
    NoSuchIndex { index: usize, count: usize, seen: String },
}

/// The adapter `request` picks among `reports`: its index in `reports`.
pub fn choose(reports: &[AdapterReport], request: &AdapterRequest) -> Result<usize, NoAdapter> {
    let seen = || reports.iter().map(AdapterReport::describe).collect::<Vec<_>>().join("; ");
    let qualifying = qualifying(reports, request)?;
    match request.index {
        Some(index) => qualifying.get(index).copied().ok_or(NoAdapter::NoSuchIndex {
            index,
            count: qualifying.len(),
            seen: seen(),
        }),
        // The best rank, the first enumerated among equals.
        None => Ok(*qualifying
            .iter()
            .max_by_key(|&&i| (reports[i].rank(), std::cmp::Reverse(i)))
            .expect("qualifying is not empty")),
    }
}

/// The adapters `request` may use, in enumeration order (what `--device N` counts): those the
/// name matches, or without a name every hardware adapter. Never empty when it succeeds.
pub fn qualifying(
    reports: &[AdapterReport],
    request: &AdapterRequest,
) -> Result<Vec<usize>, NoAdapter> {
    if reports.is_empty() {
        return Err(NoAdapter::None);
    }
    let seen = || reports.iter().map(AdapterReport::describe).collect::<Vec<_>>().join("; ");
    Ok(match &request.name {
        Some(name) => {
            let name = name.to_lowercase();
            let found: Vec<usize> = (0..reports.len())
                .filter(|&i| reports[i].name.to_lowercase().contains(&name))
                .collect();
            if found.is_empty() {
                return Err(NoAdapter::NoMatch { name: name.clone(), seen: seen() });
            }
            found
        }
        None => {
            let found: Vec<usize> = (0..reports.len()).filter(|&i| !reports[i].software).collect();
            if found.is_empty() {
                return Err(NoAdapter::OnlySoftware { seen: seen() });
            }
            found
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(index: usize, name: &str, kind: &str) -> AdapterReport {
        AdapterReport {
            index,
            name: name.into(),
            api: "Vulkan".into(),
            kind: kind.into(),
            driver: "test".into(),
            software: kind == "Cpu",
            max_binding: 1 << 27,
            max_buffer: 1 << 31,
            max_workgroups: 65535,
            max_storage_buffers: 1024,
            timestamps: true,
        }
    }

    #[test]
    fn software_adapters_only_when_named() {
        let only_cpu = [report(0, "llvmpipe (LLVM 15)", "Cpu")];
        assert!(matches!(
            choose(&only_cpu, &AdapterRequest::default()),
            Err(NoAdapter::OnlySoftware { .. })
        ));
        let named = AdapterRequest { name: Some("LLVMpipe".into()), index: None };
        assert_eq!(choose(&only_cpu, &named), Ok(0));
    }

    #[test]
    fn prefers_discrete_then_enumeration_order() {
        let all = [
            report(0, "llvmpipe", "Cpu"),
            report(1, "Intel UHD", "IntegratedGpu"),
            report(2, "NVIDIA H100", "DiscreteGpu"),
            report(3, "NVIDIA H100", "DiscreteGpu"),
        ];
        assert_eq!(choose(&all, &AdapterRequest::default()), Ok(2));
        let second = AdapterRequest { name: None, index: Some(1) };
        assert_eq!(choose(&all, &second), Ok(2), "index counts qualifying adapters in order");
        let third = AdapterRequest { name: Some("h100".into()), index: Some(1) };
        assert_eq!(choose(&all, &third), Ok(3));
        let missing = AdapterRequest { name: Some("h100".into()), index: Some(2) };
        assert!(matches!(choose(&all, &missing), Err(NoAdapter::NoSuchIndex { count: 2, .. })));
    }

    #[test]
    fn names_what_it_saw() {
        let err = choose(
            &[report(0, "llvmpipe", "Cpu")],
            &AdapterRequest { name: Some("radeon".into()), index: None },
        )
        .unwrap_err();
        assert!(err.to_string().contains("llvmpipe"), "{err}");
        assert_eq!(choose(&[], &AdapterRequest::default()), Err(NoAdapter::None));
    }
}
