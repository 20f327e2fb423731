//! The logged forms of the wire types whose own serde form Foxglove cannot read (see the
//! module doc of [`crate::log`]).

/// [`wire::Command`] as logged: an object with a `kind` and only that kind's fields.
pub(super) mod command_repr {
    use schemars::JsonSchema;
    use serde::de::Error as _;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use wire::Command;

    /// Empty, Input (v_t) or Sequence (U_t, q_t).
    // No doc comments on the variants: schemars would turn the enum into a `oneOf` of
    // described constants, which Foxglove accepts for numbers only.
    #[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, PartialEq, Eq)]
    enum Kind {
        Empty,
        Input,
        Sequence,
    }

    /// Borrowing form, so that logging a command copies nothing.
    #[derive(Serialize)]
    struct Out<'a> {
        kind: Kind,
        #[serde(skip_serializing_if = "Option::is_none")]
        input: Option<&'a [f64]>,
        #[serde(skip_serializing_if = "Option::is_none")]
        q: Option<u64>,
        #[serde(skip_serializing_if = "Option::is_none")]
        inputs: Option<Rows<'a>>,
    }

    struct Rows<'a>(&'a [Vec<f64>]);

    impl Serialize for Rows<'_> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            #[derive(Serialize)]
            struct Row<'a> {
                u: &'a [f64],
            }
            s.collect_seq(self.0.iter().map(|u| Row { u }))
        }
    }

    /// The command; only the fields of its kind are present.
    // The decoding form is also the schema's source: what is read back is what is described.
    // The absent fields are described by their type alone: Foxglove takes no `null` type.
    #[derive(Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub(in crate::log) struct LoggedCommand {
        kind: Kind,
        /// Input: the reference or input update v_t.
        #[serde(default)]
        #[schemars(with = "Vec<f64>")]
        input: Option<Vec<f64>>,
        /// Sequence: time stamp q_t.
        #[serde(default)]
        #[schemars(with = "u64")]
        q: Option<u64>,
        /// Sequence: inputs[k] is for step + k.
        #[serde(default)]
        #[schemars(with = "Vec<RowIn>")]
        inputs: Option<Vec<RowIn>>,
    }

    /// One input of a sequence.
    #[derive(Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    struct RowIn {
        u: Vec<f64>,
    }

    /// Writes `c` in the logged form.
    pub fn serialize<S: Serializer>(c: &Command, s: S) -> Result<S::Ok, S::Error> {
        let out = match c {
            Command::Empty => Out {
                kind: Kind::Empty,
                input: None,
                q: None,
                inputs: None,
            },
            Command::Input(v) => Out {
                kind: Kind::Input,
                input: Some(v),
                q: None,
                inputs: None,
            },
            Command::Sequence { q, inputs } => Out {
                kind: Kind::Sequence,
                input: None,
                q: Some(*q),
                inputs: Some(Rows(inputs)),
            },
        };
        out.serialize(s)
    }

    /// Reads the logged form, rejecting fields of another kind.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Command, D::Error> {
        let c = LoggedCommand::deserialize(d)?;
        match (c.kind, c.input, c.q, c.inputs) {
            (Kind::Empty, None, None, None) => Ok(Command::Empty),
            (Kind::Input, Some(v), None, None) => Ok(Command::Input(v)),
            (Kind::Sequence, None, Some(q), Some(rows)) => Ok(Command::Sequence {
                q,
                inputs: rows.into_iter().map(|r| r.u).collect(),
            }),
            (Kind::Empty, ..) => Err(D::Error::custom("an Empty command has no other fields")),
            (Kind::Input, ..) => Err(D::Error::custom("an Input command has exactly `input`")),
            (Kind::Sequence, ..) => Err(D::Error::custom(
                "a Sequence command has exactly `q` and `inputs`",
            )),
        }
    }
}

/// `Option<wire::Uplink>` as logged: the uplink with its command in [`command_repr`] form.
pub(super) mod uplink_repr {
    use schemars::JsonSchema;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use wire::{Command, Uplink};

    #[derive(Serialize)]
    struct Out<'a> {
        step: u64,
        command: CommandRef<'a>,
    }

    struct CommandRef<'a>(&'a Command);

    impl Serialize for CommandRef<'_> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            super::command_repr::serialize(self.0, s)
        }
    }

    /// The uplink packet accepted for this step; absent when none.
    #[derive(Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    pub(in crate::log) struct LoggedUplink {
        /// Step the command is for.
        step: u64,
        /// The command.
        #[serde(with = "super::command_repr")]
        #[schemars(with = "super::command_repr::LoggedCommand")]
        command: Command,
    }

    /// Writes the uplink with its command in the logged form.
    pub fn serialize<S: Serializer>(u: &Option<Uplink>, s: S) -> Result<S::Ok, S::Error> {
        match u {
            Some(u) => Out {
                step: u.step,
                command: CommandRef(&u.command),
            }
            .serialize(s),
            None => s.serialize_none(),
        }
    }

    /// Reads the logged form back.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Uplink>, D::Error> {
        Ok(Option::<LoggedUplink>::deserialize(d)?.map(|u| Uplink {
            step: u.step,
            command: u.command,
        }))
    }
}
