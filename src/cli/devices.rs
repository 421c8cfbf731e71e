//! `physsplat devices`: the adapters wgpu sees, their limits, and which one a job would use.

use std::io::Write;

use super::exit::Failure;
use crate::gpu::{ADAPTER_ENV, AdapterRequest, choose, qualifying, survey};

pub fn devices() -> Result<(), Failure> {
    let reports = survey();
    let mut out = std::io::stdout().lock();
    let mut lines = Vec::new();
    if reports.is_empty() {
        lines.push("no GPU adapters (no Vulkan, Metal or DX12 driver found)".to_string());
    }
    let request = AdapterRequest::from_env();
    let usable = qualifying(&reports, &request).unwrap_or_default();
    for r in &reports {
        let device = match usable.iter().position(|&i| i == r.index) {
            Some(k) => format!("--device {k}"),
            None => "not used".to_string(),
        };
        lines.push(format!("{}  {}  [{device}]", r.index, r.describe()));
        lines.push(format!(
            "   largest storage binding {} MiB, largest buffer {} MiB, {} workgroups a dimension, \
             {} storage buffers a kernel, {}",
            r.max_binding >> 20,
            r.max_buffer >> 20,
            r.max_workgroups,
            r.max_storage_buffers,
            if r.timestamps {
                "timestamps between commands (device times per kernel and per frame)"
            } else {
                "no timestamps between commands (no device times)"
            }
        ));
    }
    let named = match &request.name {
        Some(name) => format!(" ({ADAPTER_ENV}={name})"),
        None => String::new(),
    };
    match choose(&reports, &request) {
        Ok(i) => {
            let why = if request.name.is_some() {
                "named in the environment"
            } else {
                "the preferred hardware GPU: discrete over integrated, then the first listed"
            };
            lines.push(format!(
                "backend = \"auto\" or \"gpu\" (simulation and render){named}: adapter {i}, {} ({why})",
                reports[i].name
            ));
        }
        Err(e) => {
            lines.push(format!("backend = \"auto\"{named}: the CPU, because {e}"));
            lines.push(format!("backend = \"gpu\"{named}: exit 76, because {e}"));
        }
    }
    if let Some(hint) = crate::gpu::driver_hint::nvidia_without_vulkan(&reports) {
        lines.push(format!("hint: {hint}"));
    }
    // A closed pipe (`physsplat devices | head`) is not an error.
    let _ = writeln!(out, "{}", lines.join("\n"));
    Ok(())
}
