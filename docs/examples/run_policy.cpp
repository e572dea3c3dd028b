// Runs an rfsr policy exported with `learner export --format onnx` through
// onnxruntime's C++ API: reads the observation layout from the model's
// metadata, feeds one observation, prints the action. Not built by rfsr's CI.
//
//   g++ -std=c++17 run_policy.cpp -I$ORT/include -L$ORT/lib -lonnxruntime -o run_policy
//   ./run_policy policy.onnx
//
// The input `obs` is one row per robot state, raw (unnormalized), in the order
// of the JSON list in metadata `rfsr.observation`; the output `action` is one
// rate command per entry of `rfsr.action`, in [-1, 1] (times
// `rfsr.action_scale` [rad/s]).
#include <onnxruntime_cxx_api.h>

#include <array>
#include <iostream>
#include <vector>

int main(int argc, char** argv) {
  if (argc != 2) {
    std::cerr << "usage: run_policy policy.onnx\n";
    return 2;
  }
  Ort::Env env(ORT_LOGGING_LEVEL_WARNING, "rfsr");
  Ort::SessionOptions options;
  options.SetIntraOpNumThreads(1);  // a 128-64-64 MLP: one thread is fastest
  Ort::Session session(env, argv[1], options);

  Ort::AllocatorWithDefaultOptions alloc;
  Ort::ModelMetadata meta = session.GetModelMetadata();
  auto layout = meta.LookupCustomMetadataMapAllocated("rfsr.observation", alloc);
  std::cout << "observation layout: " << layout.get() << "\n";

  // [batch, obs_dim]: batch is symbolic (-1), obs_dim fixed.
  auto shape = session.GetInputTypeInfo(0).GetTensorTypeAndShapeInfo().GetShape();
  const int64_t obs_dim = shape[1];
  std::vector<float> obs(obs_dim, 0.0f);
  obs[3] = 1.0f;  // the base quaternion's w: replace with the robot's state

  std::array<int64_t, 2> dims{1, obs_dim};
  Ort::MemoryInfo memory = Ort::MemoryInfo::CreateCpu(OrtArenaAllocator, OrtMemTypeDefault);
  Ort::Value input = Ort::Value::CreateTensor<float>(memory, obs.data(), obs.size(), dims.data(), dims.size());
  const char* inputs[] = {"obs"};
  const char* outputs[] = {"action"};
  auto result = session.Run(Ort::RunOptions{nullptr}, inputs, &input, 1, outputs, 1);

  const float* action = result[0].GetTensorData<float>();
  const auto n = result[0].GetTensorTypeAndShapeInfo().GetShape()[1];
  for (int64_t i = 0; i < n; ++i) std::cout << (i ? " " : "action: ") << action[i];
  std::cout << "\n";
  return 0;
}
