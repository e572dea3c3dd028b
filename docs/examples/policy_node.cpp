// A ROS 2 node (rclcpp) around an rfsr policy exported to ONNX: it takes the
// observation as a std_msgs/Float32MultiArray on `rfsr/observation` (raw, in
// the order of the model's `rfsr.observation` metadata) and publishes the
// action on `rfsr/command` (in [-1, 1], the order of `rfsr.action`). Not
// built by rfsr's CI; a sketch to copy into a package (ament_cmake, linked
// against onnxruntime).
//
//   ros2 run rfsr_policy policy_node --ros-args -p model:=/path/policy.onnx
#include <onnxruntime_cxx_api.h>

#include <rclcpp/rclcpp.hpp>
#include <std_msgs/msg/float32_multi_array.hpp>

#include <array>
#include <memory>

class PolicyNode : public rclcpp::Node {
 public:
  PolicyNode()
      : Node("rfsr_policy"),
        env_(ORT_LOGGING_LEVEL_WARNING, "rfsr"),
        session_(env_, declare_parameter<std::string>("model", "policy.onnx").c_str(), Ort::SessionOptions{}),
        memory_(Ort::MemoryInfo::CreateCpu(OrtArenaAllocator, OrtMemTypeDefault)) {
    obs_dim_ = session_.GetInputTypeInfo(0).GetTensorTypeAndShapeInfo().GetShape()[1];
    command_ = create_publisher<std_msgs::msg::Float32MultiArray>("rfsr/command", 1);
    observation_ = create_subscription<std_msgs::msg::Float32MultiArray>(
        "rfsr/observation", 1, [this](std_msgs::msg::Float32MultiArray::SharedPtr msg) { act(*msg); });
  }

 private:
  void act(std_msgs::msg::Float32MultiArray& obs) {
    if (static_cast<int64_t>(obs.data.size()) != obs_dim_) {
      RCLCPP_ERROR(get_logger(), "observation has %zu entries, the policy takes %ld", obs.data.size(), obs_dim_);
      return;
    }
    std::array<int64_t, 2> dims{1, obs_dim_};
    Ort::Value input = Ort::Value::CreateTensor<float>(memory_, obs.data.data(), obs.data.size(), dims.data(), 2);
    const char* in[] = {"obs"};
    const char* out[] = {"action"};
    auto result = session_.Run(Ort::RunOptions{nullptr}, in, &input, 1, out, 1);
    const float* a = result[0].GetTensorData<float>();
    std_msgs::msg::Float32MultiArray cmd;
    cmd.data.assign(a, a + result[0].GetTensorTypeAndShapeInfo().GetShape()[1]);
    command_->publish(cmd);
  }

  Ort::Env env_;
  Ort::Session session_;
  Ort::MemoryInfo memory_;
  int64_t obs_dim_ = 0;
  rclcpp::Publisher<std_msgs::msg::Float32MultiArray>::SharedPtr command_;
  rclcpp::Subscription<std_msgs::msg::Float32MultiArray>::SharedPtr observation_;
};

int main(int argc, char** argv) {
  rclcpp::init(argc, argv);
  rclcpp::spin(std::make_shared<PolicyNode>());
  rclcpp::shutdown();
  return 0;
}
