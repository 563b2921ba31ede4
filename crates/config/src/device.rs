//! libtorch devices by name (`cpu`, `cuda`, `cuda:N`), checked against the devices libtorch
//! sees on this machine.

use crate::error::ConfigError;

/// The tch device of a name: "cpu", "cuda" or "cuda:N"; an error when CUDA is asked for and
/// libtorch has none.
pub fn parse_device(name: &str) -> Result<tch::Device, ConfigError> {
    let n = name.trim().to_ascii_lowercase();
    let bad = |problem: String, fix: &str| {
        ConfigError::key("", "device", format!("{name:?}"), problem, fix)
    };
    let device = match n.as_str() {
        "cpu" => tch::Device::Cpu,
        "cuda" => tch::Device::Cuda(0),
        _ => match n
            .strip_prefix("cuda:")
            .and_then(|i| i.parse::<usize>().ok())
        {
            Some(i) => tch::Device::Cuda(i),
            None => return Err(bad("not a device".into(), "use cpu, cuda or cuda:N")),
        },
    };
    if let tch::Device::Cuda(i) = device {
        let seen = if tch::Cuda::is_available() {
            tch::Cuda::device_count()
        } else {
            0
        };
        if i >= seen as usize {
            return Err(bad(
                format!("libtorch sees {seen} CUDA device(s)"),
                "use cpu, or cuda:N on a machine with a CUDA device",
            ));
        }
    }
    Ok(device)
}
