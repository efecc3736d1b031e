<!-- flexjoint without the simulator: supervisor (phase logic + recorder), controller and the
     arm's markers, for an arm (a driver or a simulator) that already publishes the contract's
     topics in NAMESPACE. `ros2 launch flexjoint control.launch.xml params_file:=my_arm.yaml`;
     `flexjoint bringup` with an external arm starts the same nodes from this file. -->
<launch>
  <arg name="params_file" default="$(find-pkg-share flexjoint)/config/paper.yaml"
       description="ROS 2 parameter file of every node (arm, constraints, control, task)"/>
  <arg name="mode" default="realtime" description="simulator.mode: realtime or lockstep"/>
  <arg name="bag" default="''"
       description="bag directory to write ('': runs/bringup_TIME; quoted: a YAML empty string)"/>
  <arg name="duration" default="0.0"
       description="task time to record after the origin [s]; 0: until Ctrl-C"/>
  <arg name="namespace" default="" description="namespace of the arm's topics (none by default)"/>

  <node pkg="flexjoint" exec="supervisor" name="supervisor" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="simulator.mode" value="$(var mode)"/>
    <param name="bag" value="$(var bag)"/>
    <param name="duration" value="$(var duration)"/>
  </node>
  <node pkg="flexjoint" exec="controller" name="controller" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="simulator.mode" value="$(var mode)"/>
  </node>
  <node pkg="flexjoint" exec="markers" name="markers" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
  </node>
</launch>
