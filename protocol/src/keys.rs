//! Key expressions of the stack, as functions of the robot id: call sites never type a key.

/// Why a robot id cannot be used in a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("robot id {0:?} must be 1-64 characters of [A-Za-z0-9_-]")]
pub struct RobotIdError(pub String);

/// Checks that `robot` is a single, wildcard-free key chunk.
pub fn validate_robot_id(robot: &str) -> Result<(), RobotIdError> {
    let ok = !robot.is_empty()
        && robot.len() <= 64
        && robot
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(RobotIdError(robot.to_string()))
    }
}

/// Root of everything one robot publishes: `panto/<robot>`.
pub fn robot_root(robot: &str) -> String {
    format!("panto/{robot}")
}

/// Everything of one robot, for recording: `panto/<robot>/**`.
pub fn all(robot: &str) -> String {
    format!("panto/{robot}/**")
}

pub fn sensors(robot: &str) -> String {
    format!("panto/{robot}/plant/sensors")
}

pub fn truth(robot: &str) -> String {
    format!("panto/{robot}/plant/truth")
}

pub fn command(robot: &str) -> String {
    format!("panto/{robot}/controller/command")
}

pub fn estimate(robot: &str) -> String {
    format!("panto/{robot}/observer/estimate")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_of_robot_r0() {
        assert_eq!(sensors("r0"), "panto/r0/plant/sensors");
        assert_eq!(command("r0"), "panto/r0/controller/command");
        assert_eq!(estimate("r0"), "panto/r0/observer/estimate");
        assert_eq!(truth("r0"), "panto/r0/plant/truth");
        assert_eq!(all("r0"), "panto/r0/**");
    }

    #[test]
    fn robot_ids_are_single_chunks() {
        assert!(validate_robot_id("r0").is_ok());
        for bad in ["", "a/b", "*", "r$", "r 0"] {
            assert!(validate_robot_id(bad).is_err(), "{bad}");
        }
    }
}
