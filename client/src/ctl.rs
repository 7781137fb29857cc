//! The operator side of `<rig>/control`: one request, one answer within a second, and clear
//! words when rigd is not running, not answering, or refuses.

use std::time::{Duration, Instant};

use iceoryx2::prelude::PortFactory;

use anyhow::{Result, anyhow, bail};
use rig_control::config::RuntimeKey;
use rig_protocol::{
    ControlError, ControlOp, ControlRequest, ControlResponse, Mode, RigName, read_text, write_text,
};
use rig_runtime::{NodeOptions, ProtocolError, RigNode, create_node, open_control_existing};

/// How long an operator command may take before rigctl gives up.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(1);

pub struct Ctl {
    _node: RigNode,
    client: iceoryx2::port::client::Client<
        iceoryx2::service::ipc::Service,
        ControlRequest,
        (),
        ControlResponse,
        (),
    >,
    next_id: u64,
}

/// A refusal or failure reported by rigd.
#[derive(Debug)]
pub struct Refused {
    pub code: ControlError,
    pub message: String,
    pub response: ControlResponse,
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "rigd refused ({}): {}", self.code, self.message)
    }
}

impl std::error::Error for Refused {}

impl Ctl {
    pub fn connect(rig: &RigName) -> Result<Self> {
        let node = create_node(
            rig,
            &NodeOptions {
                node_name: "rigctl".into(),
            },
        )?;
        let service = match open_control_existing(&node) {
            Ok(s) => s,
            Err(e @ ProtocolError::NotRunning { .. }) => bail!("{e}"),
            Err(e) => bail!("{e}"),
        };
        if service.dynamic_config().number_of_servers() == 0 {
            bail!(
                "rigd is not running on rig {:?} (its control service has no server; start \
                 `rigd --rig {}`)",
                rig.as_str(),
                rig.as_str()
            );
        }
        let client = service
            .client_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a control client: {e:?}"))?;
        Ok(Self {
            _node: node,
            client,
            next_id: (std::process::id() as u64) << 32,
        })
    }

    /// Sends a request and waits for its answer.
    pub fn request(&mut self, mut req: ControlRequest) -> Result<ControlResponse> {
        self.next_id += 1;
        req.request_id = self.next_id;
        let pending = self
            .client
            .send_copy(req)
            .map_err(|e| anyhow!("cannot send the request: {e:?}"))?;
        let start = Instant::now();
        loop {
            if let Some(resp) = pending
                .receive()
                .map_err(|e| anyhow!("cannot receive the answer: {e:?}"))?
            {
                let r = *resp;
                if r.error != ControlError::Ok as u32 {
                    let code = ControlError::from_u32(r.error).unwrap_or(ControlError::NotAllowed);
                    return Err(Refused {
                        code,
                        message: read_text(&r.message),
                        response: r,
                    }
                    .into());
                }
                return Ok(r);
            }
            if start.elapsed() > ANSWER_TIMEOUT {
                bail!("rigd did not answer within {ANSWER_TIMEOUT:?} (is it stuck or overloaded?)");
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    pub fn op(&mut self, op: ControlOp) -> Result<ControlResponse> {
        self.request(ControlRequest::new(0, op))
    }

    pub fn set_mode(&mut self, mode: Mode) -> Result<ControlResponse> {
        let mut r = ControlRequest::new(0, ControlOp::SetMode);
        r.mode = mode as u32;
        self.request(r)
    }

    pub fn set(&mut self, key: &str, value: f64) -> Result<ControlResponse> {
        let mut r = ControlRequest::new(0, ControlOp::SetParam);
        write_text(&mut r.key, key);
        r.value = value;
        self.request(r)
    }

    pub fn get(&mut self, key: &str) -> Result<ControlResponse> {
        let mut r = ControlRequest::new(0, ControlOp::GetParam);
        write_text(&mut r.key, key);
        self.request(r)
    }
}

/// A run-time parameter's value: a number, or one of an enumeration's words turned into its
/// code (the words of rig-control's run-time key table).
pub fn parse_value(key: &str, value: &str) -> Result<f64> {
    let named = RuntimeKey::find(key).and_then(|k| k.code_of(value));
    if let Some(v) = named {
        return Ok(v);
    }
    value
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| anyhow!("{key}={value}: the value must be a number"))
}

/// An operator command: what `rigctl arm|disarm|reset|mode|set|get` send, and what a Foxglove
/// client may call through `rigctl serve --allow-control`.
#[derive(Debug, Clone, PartialEq)]
pub enum Operator {
    Arm,
    Disarm,
    Reset,
    Mode(Mode),
    Set { key: String, value: f64 },
    Get { key: String },
}

impl Operator {
    /// `command` as rigctl's subcommand names it, `arg` as typed after it (`mode residual`,
    /// `set residual.hysteresis=0.03`, `get residual.law`).
    pub fn parse(command: &str, arg: Option<&str>) -> Result<Self> {
        let need = |what: &str| {
            arg.map(str::trim)
                .filter(|a| !a.is_empty())
                .ok_or_else(|| anyhow!("{command}: give {what}"))
        };
        Ok(match command {
            "arm" => Self::Arm,
            "disarm" => Self::Disarm,
            "reset" => Self::Reset,
            "mode" => {
                let m = need("a mode")?;
                Self::Mode(Mode::parse(m).ok_or_else(|| {
                    anyhow!("mode {m:?}: use combined, shock, residual, passive-on or passive-off")
                })?)
            }
            "set" => {
                let a = need("KEY=VALUE")?;
                let (key, value) = a
                    .split_once('=')
                    .ok_or_else(|| anyhow!("{a:?}: write KEY=VALUE"))?;
                let key = key.trim().to_string();
                let value = parse_value(&key, value.trim())?;
                Self::Set { key, value }
            }
            "get" => Self::Get {
                key: need("a KEY")?.to_string(),
            },
            other => bail!("unknown command {other:?}: use arm, disarm, reset, mode, set or get"),
        })
    }

    /// The command as a bridge takes it (`rigctl serve`'s service, `rig-bridge`'s queryable):
    /// JSON `{"command", "arg"}` that [`Operator::parse`] reads back to the same command.
    pub fn request_json(&self) -> serde_json::Value {
        use serde_json::json;
        match self {
            Self::Arm => json!({"command": "arm"}),
            Self::Disarm => json!({"command": "disarm"}),
            Self::Reset => json!({"command": "reset"}),
            Self::Mode(m) => json!({"command": "mode", "arg": m.as_str()}),
            Self::Set { key, value } => json!({"command": "set", "arg": format!("{key}={value}")}),
            Self::Get { key } => json!({"command": "get", "arg": key}),
        }
    }

    /// Sends the command; rigd's answer as the line rigctl prints.
    pub fn send(&self, ctl: &mut Ctl) -> Result<String> {
        Ok(match self {
            Self::Arm => read_text(&ctl.op(ControlOp::Arm)?.message),
            Self::Disarm => read_text(&ctl.op(ControlOp::Disarm)?.message),
            Self::Reset => read_text(&ctl.op(ControlOp::ResetFault)?.message),
            Self::Mode(m) => read_text(&ctl.set_mode(*m)?.message),
            Self::Set { key, value } => read_text(&ctl.set(key, *value)?.message),
            Self::Get { key } => format!("{key} = {}", ctl.get(key)?.value),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operator_commands_parse_like_the_subcommands() {
        assert_eq!(Operator::parse("arm", None).unwrap(), Operator::Arm);
        assert_eq!(
            Operator::parse("mode", Some("residual")).unwrap(),
            Operator::Mode(Mode::Residual)
        );
        assert_eq!(
            Operator::parse("set", Some("residual.law=accel-vel")).unwrap(),
            Operator::Set {
                key: "residual.law".into(),
                value: 1.0
            }
        );
        assert_eq!(
            Operator::parse("get", Some(" residual.hysteresis ")).unwrap(),
            Operator::Get {
                key: "residual.hysteresis".into()
            }
        );
        for op in [
            Operator::Arm,
            Operator::Disarm,
            Operator::Reset,
            Operator::Mode(Mode::PassiveOff),
            Operator::Set {
                key: "residual.hysteresis".into(),
                value: 0.031,
            },
            Operator::Get {
                key: "residual.law".into(),
            },
        ] {
            let j = op.request_json();
            let back = Operator::parse(j["command"].as_str().unwrap(), j["arg"].as_str());
            assert_eq!(back.unwrap(), op, "{j}");
        }
        for (c, a, why) in [
            ("mode", None, "give a mode"),
            ("mode", Some("fast"), "use combined"),
            ("set", Some("residual.hysteresis"), "KEY=VALUE"),
            ("set", Some("residual.hysteresis=inf"), "must be a number"),
            ("launch", None, "unknown command"),
        ] {
            let e = Operator::parse(c, a).unwrap_err().to_string();
            assert!(e.contains(why), "{c} {a:?}: {e}");
        }
    }
}
