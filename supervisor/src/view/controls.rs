//! What a viewer may change, without I/O: the controller's configuration as Foxglove
//! parameters, and the circle, hold and stop services' requests. Every change still goes
//! through the controller's config or trajectory queryable and its validation: nothing here
//! decides what is safe, it only reads what the viewer sent.

use foxglove::websocket::{Parameter, ParameterValue};
use panto_protocol::{
    CircleParams, ConfigReply, ConfigRequest, Measurement, RequestError, TrajectoryCommand,
};
use schemars::JsonSchema;
use serde::Deserialize;

/// The parameters a viewer may set, by name (the configuration request's fields).
pub const KP: &str = "kp_per_s2";
pub const KV: &str = "kv_per_s";
pub const MEASUREMENT: &str = "measurement";
pub const DOB: &str = "dob";
/// Shown, not settable (the configuration file's).
pub const RATE: &str = "rate_hz";
pub const ESTIMATE_DELAY: &str = "estimate_delay_steps";

/// The controller's configuration as parameters.
pub fn parameters_of(reply: &ConfigReply) -> Vec<Parameter> {
    vec![
        Parameter::float64(KP, reply.kp_per_s2),
        Parameter::float64(KV, reply.kv_per_s),
        Parameter::string(
            MEASUREMENT,
            match reply.measurement {
                Measurement::Joint => "joint",
                Measurement::Task => "task",
            },
        ),
        Parameter::bool(DOB, reply.dob),
        Parameter::float64(RATE, reply.rate_hz),
        Parameter::integer(ESTIMATE_DELAY, i64::from(reply.estimate_delay_steps)),
    ]
}

/// Only the parameters named (all when `names` is empty).
pub fn named(parameters: Vec<Parameter>, names: &[String]) -> Vec<Parameter> {
    if names.is_empty() {
        return parameters;
    }
    parameters
        .into_iter()
        .filter(|p| names.contains(&p.name))
        .collect()
}

fn number(p: &Parameter) -> Result<f64, RequestError> {
    match p.value {
        Some(ParameterValue::Float64(v)) => Ok(v),
        Some(ParameterValue::Integer(v)) => Ok(v as f64),
        _ => Err(RequestError::new(field(&p.name), "must be a number")),
    }
}

/// The request field a parameter name stands for (`request` for a name that is none).
fn field(name: &str) -> &'static str {
    [KP, KV, MEASUREMENT, DOB, RATE, ESTIMATE_DELAY]
        .into_iter()
        .find(|f| *f == name)
        .unwrap_or("request")
}

/// The configuration request for parameters a viewer set; a value of the wrong type, an
/// unknown or a read-only name refuses the whole request, naming the parameter.
pub fn request_of(parameters: &[Parameter]) -> Result<ConfigRequest, RequestError> {
    let mut request = ConfigRequest::unchanged();
    for p in parameters {
        match p.name.as_str() {
            KP => request.kp_per_s2 = Some(number(p)?),
            KV => request.kv_per_s = Some(number(p)?),
            MEASUREMENT => {
                request.measurement = Some(match &p.value {
                    Some(ParameterValue::String(s)) if s == "joint" => Measurement::Joint,
                    Some(ParameterValue::String(s)) if s == "task" => Measurement::Task,
                    _ => {
                        return Err(RequestError::new(
                            MEASUREMENT,
                            "must be \"joint\" or \"task\"",
                        ))
                    }
                })
            }
            DOB => {
                request.dob = Some(match p.value {
                    Some(ParameterValue::Bool(b)) => b,
                    _ => return Err(RequestError::new(DOB, "must be true or false")),
                })
            }
            RATE | ESTIMATE_DELAY => {
                return Err(RequestError::new(
                    field(&p.name),
                    "read-only: set it in the configuration file the nodes start with",
                ))
            }
            other => {
                return Err(RequestError::request(format!(
                    "no parameter {other:?}; settable: {KP}, {KV}, {MEASUREMENT}, {DOB}"
                )))
            }
        }
    }
    Ok(request)
}

/// The circle service's request (JSON): the `circle` command's defaults for what is left out.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CircleCall {
    pub radius_m: f64,
    #[serde(default = "default_center")]
    pub center_m: [f64; 2],
    #[serde(default = "default_period")]
    pub period_s: f64,
    #[serde(default = "default_turns")]
    pub turns: f64,
    #[serde(default = "default_ramp")]
    pub ramp_s: f64,
}

/// The hold service's request (JSON).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HoldCall {
    #[serde(default = "default_center")]
    pub position_m: [f64; 2],
}

/// The stop service's request: nothing (an empty payload or `{}`).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StopCall {}

fn default_center() -> [f64; 2] {
    [0.015, 0.065]
}
fn default_period() -> f64 {
    2.0
}
fn default_turns() -> f64 {
    3.0
}
fn default_ramp() -> f64 {
    0.5
}

/// A service's JSON request; an empty payload is `{}`.
fn parse<T: for<'de> Deserialize<'de>>(payload: &[u8]) -> Result<T, RequestError> {
    let payload = if payload.iter().all(u8::is_ascii_whitespace) {
        b"{}".as_slice()
    } else {
        payload
    };
    serde_json::from_slice(payload).map_err(|e| RequestError::request(e.to_string()))
}

/// The trajectory command a service call asks for: `circle`, `hold` or `stop`.
pub fn service_command(service: &str, payload: &[u8]) -> Result<TrajectoryCommand, RequestError> {
    match service {
        "circle" => {
            let c: CircleCall = parse(payload)?;
            Ok(TrajectoryCommand::Circle(CircleParams {
                center_m: c.center_m,
                radius_m: c.radius_m,
                period_s: c.period_s,
                turns: c.turns,
                ramp_s: c.ramp_s,
            }))
        }
        "hold" => {
            let h: HoldCall = parse(payload)?;
            Ok(TrajectoryCommand::Hold {
                position_m: h.position_m,
            })
        }
        "stop" => {
            let _: StopCall = parse(payload)?;
            Ok(TrajectoryCommand::Stop)
        }
        other => Err(RequestError::request(format!("no service {other:?}"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::Header;

    fn reply() -> ConfigReply {
        ConfigReply {
            header: Header::new(0, 0),
            accepted: true,
            reason: String::new(),
            measurement: Measurement::Task,
            dob: true,
            kp_per_s2: 6.0e4,
            kv_per_s: 490.0,
            rate_hz: 1e4,
            estimate_delay_steps: 1,
        }
    }

    #[test]
    fn parameters_set_become_one_request_and_whole_numbers_count_as_gains() {
        let request = request_of(&[
            Parameter::integer(KP, 50_000),
            Parameter::float64(KV, 400.5),
            Parameter::string(MEASUREMENT, "joint"),
            Parameter::bool(DOB, false),
        ])
        .unwrap();
        assert_eq!(request.kp_per_s2, Some(50_000.0));
        assert_eq!(request.kv_per_s, Some(400.5));
        assert_eq!(request.measurement, Some(Measurement::Joint));
        assert_eq!(request.dob, Some(false));
    }

    #[test]
    fn a_wrong_type_an_unknown_or_a_read_only_parameter_is_refused_by_name() {
        for (p, field) in [
            (Parameter::string(KP, "fast"), KP),
            (Parameter::integer(DOB, 1), DOB),
            (Parameter::string(MEASUREMENT, "psd"), MEASUREMENT),
            (Parameter::float64(RATE, 1e3), RATE),
            (Parameter::float64("ki", 1.0), "request"),
        ] {
            let e = request_of(&[p]).unwrap_err();
            assert_eq!(e.field, field, "{e}");
        }
    }

    #[test]
    fn the_configuration_reads_back_as_parameters() {
        let p = parameters_of(&reply());
        assert_eq!(p[0], Parameter::float64(KP, 6.0e4));
        assert_eq!(p[2], Parameter::string(MEASUREMENT, "task"));
        assert_eq!(
            named(p, &[DOB.to_string()]),
            vec![Parameter::bool(DOB, true)]
        );
    }

    #[test]
    fn services_take_json_with_the_cli_defaults_and_refuse_unknown_fields() {
        match service_command("circle", br#"{"radius_m": 5e-5}"#).unwrap() {
            TrajectoryCommand::Circle(c) => {
                assert_eq!(c.radius_m, 5e-5);
                assert_eq!(
                    (c.center_m, c.period_s, c.turns, c.ramp_s),
                    ([0.015, 0.065], 2.0, 3.0, 0.5)
                );
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            service_command("stop", b"").unwrap(),
            TrajectoryCommand::Stop
        );
        assert!(service_command("circle", br#"{"radius": 5e-5}"#).is_err());
        assert!(service_command("circle", b"\xff").is_err());
        assert!(service_command("spin", b"{}").is_err());
    }
}
