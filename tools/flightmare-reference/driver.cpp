// Writes reference trajectories of Flightmare's own quadrotor model for quadtrack's tests.
//
// This program is quadtrack's; it links Flightmare's flightlib sources (dynamics, the simple
// body-rate controller, the RK4 integrator and `Quadrotor::run`, compiled by build.sh) and drives
// them with fixed command sequences, 5 s each. Every trajectory is written three ways:
//   <sequence>-command.csv      commands (collective thrust, body rates) given to Quadrotor::run;
//   <sequence>-env.csv          normalised actions mapped as VisionEnv::step maps them, at once;
//   <sequence>-env-delayed.csv  the same actions, each applied one control step late with an
//                               all-zero command at the first step, as VisionEnv::step does.
// VisionEnv itself needs Unity and OpenCV's GUI, so its ten lines of action mapping are restated
// in `EnvActionPath` below, with the constants read from Flightmare's own dynamics object.
//
// Usage: driver <vision config.yaml> <output directory>

#include <cmath>
#include <cstdio>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include <yaml-cpp/yaml.h>

#include "flightlib/common/command.hpp"
#include "flightlib/common/quad_state.hpp"
#include "flightlib/dynamics/quadrotor_dynamics.hpp"
#include "flightlib/objects/quadrotor.hpp"

using namespace flightlib;

namespace {

constexpr Scalar kControlDt = 0.02;  // VisionEnv's sim_dt in the vision config.
constexpr int kSteps = 250;          // 5 s of control steps.

// A command in physical units: mass-normalised collective thrust and body rates.
struct PhysicalCommand {
  Scalar collective;
  Vector<3> omega;
};

// One sequence: the command wanted at control step k (k = 0 .. kSteps - 1).
struct Sequence {
  std::string name;
  std::function<PhysicalCommand(int)> at;
};

// VisionEnv's de-normalisation, from its init(): mean and std of the collective thrust are half
// the largest mass-normalised force; body rates scale with omega_max.
struct EnvActionPath {
  Vector<4> mean, std;
  explicit EnvActionPath(const QuadrotorDynamics &d) {
    const Scalar max_force = d.getForceMax();
    const Vector<3> max_omega = d.getOmegaMax();
    mean << (max_force / d.getMass()) / 2, 0.0, 0.0, 0.0;
    std << (max_force / d.getMass()) / 2, max_omega.x(), max_omega.y(), max_omega.z();
  }
  // The normalised action (rounded to float, as a policy's action is) that asks for `c`.
  Vector<4> action_for(const PhysicalCommand &c) const {
    Vector<4> a;
    a(0) = static_cast<float>((c.collective - mean(0)) / std(0));
    for (int i = 0; i < 3; ++i) a(i + 1) = static_cast<float>(c.omega(i) / std(i + 1));
    return a;
  }
  Vector<4> denormalise(const Vector<4> &a) const { return a.cwiseProduct(std) + mean; }
};

QuadState initial_state() {
  QuadState s;
  s.setZero();
  s.x(QS::POSZ) = 2.0;
  return s;
}

void write_header(FILE *f, const char *input) {
  std::fprintf(f,
               "step,t,%s0,%s1,%s2,%s3,px,py,pz,qw,qx,qy,qz,vx,vy,vz,wx,wy,wz,"
               "motor_fr,motor_bl,motor_br,motor_fl\n",
               input, input, input, input);
}

void write_row(FILE *f, int step, const Vector<4> &input, const Quadrotor &quad) {
  QuadState s;
  quad.getState(&s);
  const Vector<4> motors = quad.getMotorOmega();
  std::fprintf(f, "%d,%.17g", step, step * kControlDt);
  for (int i = 0; i < 4; ++i) std::fprintf(f, ",%.17g", input(i));
  for (int i = 0; i < 13; ++i) std::fprintf(f, ",%.17g", s.x(i));
  for (int i = 0; i < 4; ++i) std::fprintf(f, ",%.17g", motors(i));
  std::fprintf(f, "\n");
}

enum class Path { Command, Env, EnvDelayed };

bool run(const Sequence &seq, Path path, const QuadrotorDynamics &dynamics,
         const std::string &dir) {
  static const char *suffix[] = {"command", "env", "env-delayed"};
  const std::string file = dir + "/" + seq.name + "-" + suffix[static_cast<int>(path)] + ".csv";
  FILE *f = std::fopen(file.c_str(), "w");
  if (f == nullptr) {
    std::fprintf(stderr, "cannot write %s\n", file.c_str());
    return false;
  }
  // As VisionEnv::init: a default quadrotor given the config's dynamics, then reset, which
  // stops the motors.
  Quadrotor quad;
  quad.updateDynamics(dynamics);
  quad.reset(initial_state());
  const EnvActionPath env(dynamics);
  write_header(f, path == Path::Command ? "command" : "action");
  write_row(f, 0, Vector<4>::Zero(), quad);
  Vector<4> pi_act = Vector<4>::Zero();  // VisionEnv's pi_act_ after reset.
  for (int k = 0; k < kSteps; ++k) {
    const PhysicalCommand wanted = seq.at(k);
    Command cmd;
    cmd.setCmdMode(quadcmd::THRUSTRATE);
    cmd.t = (k + 1) * kControlDt;
    Vector<4> input;
    if (path == Path::Command) {
      input << wanted.collective, wanted.omega;
      cmd.collective_thrust = wanted.collective;
      cmd.omega = wanted.omega;
    } else {
      input = env.action_for(wanted);
      const Vector<4> old_pi_act = pi_act;
      pi_act = env.denormalise(input);
      const Vector<4> &applied = path == Path::EnvDelayed ? old_pi_act : pi_act;
      cmd.collective_thrust = applied(0);
      cmd.omega = applied.segment<3>(1);
    }
    if (!quad.run(cmd, kControlDt)) {
      std::fprintf(stderr, "%s: Quadrotor::run failed at step %d\n", file.c_str(), k);
      std::fclose(f);
      return false;
    }
    write_row(f, k + 1, input, quad);
  }
  std::fclose(f);
  return true;
}

std::vector<Sequence> sequences(Scalar g, Scalar collective_max) {
  const Vector<3> zero = Vector<3>::Zero();
  std::vector<Sequence> list;
  list.push_back({"hover", [=](int) { return PhysicalCommand{g, zero}; }});
  list.push_back({"climb", [=](int k) {
                    // Up for 1.5 s, coast, then brake.
                    const Scalar c = k < 75 ? g + 3.0 : (k < 150 ? g : g - 2.5);
                    return PhysicalCommand{c, zero};
                  }});
  list.push_back({"roll", [=](int k) {
                    const Scalar w = k < 25 ? 1.5 : (k < 50 ? -1.5 : (k < 100 ? 0.8 : -0.8));
                    return PhysicalCommand{g * 1.05, Vector<3>(w, 0.0, 0.0)};
                  }});
  list.push_back({"pitch-yaw", [=](int k) {
                    if (k < 30) return PhysicalCommand{g, Vector<3>(0.0, 1.2, 0.0)};
                    if (k < 60) return PhysicalCommand{g, Vector<3>(0.0, -1.2, 0.0)};
                    return PhysicalCommand{g * 1.02, Vector<3>(0.0, 0.0, k < 160 ? 1.8 : -1.0)};
                  }});
  list.push_back({"saturation", [=](int k) {
                    // Thrust beyond both ends and rates beyond their limits, alternating
                    // every 0.2 s: the clamps of the command, the mixer and the motors.
                    const int phase = (k / 10) % 4;
                    const Scalar c = phase == 0 ? 1.5 * collective_max : (phase == 2 ? -5.0 : g);
                    const Vector<3> w = phase == 1   ? Vector<3>(9.0, -9.0, 3.0)
                                        : phase == 3 ? Vector<3>(-9.0, 9.0, -3.0)
                                                     : Vector<3>(0.5, 0.5, 0.5);
                    return PhysicalCommand{c, w};
                  }});
  // Pseudo-random commands held for 0.1 s each, from a fixed seed (the CSV files record them).
  auto table = std::make_shared<std::vector<PhysicalCommand>>();
  std::mt19937_64 rng(20261215);
  std::uniform_real_distribution<Scalar> thrust(0.3 * g, 1.8 * g), rate(-3.0, 3.0);
  for (int k = 0; k < kSteps; k += 5) {
    const PhysicalCommand c{thrust(rng), Vector<3>(rate(rng), rate(rng), rate(rng) / 2.0)};
    for (int j = 0; j < 5; ++j) table->push_back(c);
  }
  list.push_back({"random", [table](int k) { return (*table)[k]; }});
  return list;
}

}  // namespace

int main(int argc, char **argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: %s <vision config.yaml> <output directory>\n", argv[0]);
    return 2;
  }
  QuadrotorDynamics dynamics;
  if (!dynamics.updateParams(YAML::LoadFile(argv[1]))) {
    std::fprintf(stderr, "%s: not a valid quadrotor_dynamics config\n", argv[1]);
    return 1;
  }
  const Scalar g = -Gz;
  const Scalar collective_max = dynamics.getForceMax() / dynamics.getMass();
  for (const Sequence &seq : sequences(g, collective_max)) {
    for (Path path : {Path::Command, Path::Env, Path::EnvDelayed}) {
      if (!run(seq, path, dynamics, argv[2])) return 1;
    }
  }
  return 0;
}
