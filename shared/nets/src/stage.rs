//! The training stage: the one enum every crate, file and command line uses for "teacher or
//! student".

use serde::{Deserialize, Serialize};
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};

/// Which policy a run trains. It decides the network (the teacher's MLP or the student's CNN),
/// the observations it reads and the features its running statistics cover.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// The state-based teacher, trained with PPO.
    Teacher,
    /// The depth-based student, trained with the variant PPO (or the PPO baseline).
    Student,
}

impl Stage {
    /// Its name in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Teacher => "teacher",
            Stage::Student => "student",
        }
    }

    /// Features of one observation that are normalised with running statistics: the whole state
    /// for the teacher, the proprioception for the student (the depth image is already in [0, 1]).
    pub fn normalised_features(self) -> usize {
        match self {
            Stage::Teacher => TEACHER_LEN,
            Stage::Student => PROPRIO_LEN,
        }
    }

    /// Whether the run learns its reward scale. The teacher's return statistics grow from what
    /// its actors see; the student keeps its teacher's, frozen, so that its rewards are on the
    /// scale the teacher's value V_ξ was fitted to (the variant PPO adds V_ξ to them), and the
    /// PPO baseline trains on the same rewards as the variant it is compared with.
    pub fn learns_reward_scale(self) -> bool {
        self == Stage::Teacher
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A stage name that is neither `teacher` nor `student`.
#[derive(Debug, thiserror::Error)]
#[error("unknown stage {0:?} (teacher or student)")]
pub struct UnknownStage(String);

impl std::str::FromStr for Stage {
    type Err = UnknownStage;

    fn from_str(name: &str) -> Result<Stage, UnknownStage> {
        match name {
            "teacher" => Ok(Stage::Teacher),
            "student" => Ok(Stage::Student),
            _ => Err(UnknownStage(name.to_owned())),
        }
    }
}
