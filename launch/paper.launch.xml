<!-- The whole flexjoint graph: the simulated arm, the supervisor (phase logic + recorder), the
     controller and the arm's markers, with one parameter file (Section 7 of the paper by
     default). `ros2 launch flexjoint paper.launch.xml mode:=lockstep bag:=runs/live`;
     `flexjoint bringup` starts the same nodes from this file. -->
<launch>
  <arg name="params_file" default="$(find-pkg-share flexjoint)/config/paper.yaml"
       description="ROS 2 parameter file of every node (arm, constraints, control, task)"/>
  <arg name="mode" default="realtime" description="simulator.mode: realtime or lockstep"/>
  <arg name="bag" default="''"
       description="bag directory to write ('': runs/bringup_TIME; quoted: a YAML empty string)"/>
  <arg name="duration" default="0.0"
       description="task time to record after the origin [s]; 0: until Ctrl-C"/>
  <arg name="namespace" default="" description="namespace of the arm's topics (none by default)"/>

  <node pkg="flexjoint" exec="simulator" name="simulator" namespace="$(var namespace)"
        output="screen">
    <param from="$(var params_file)"/>
    <param name="simulator.mode" value="$(var mode)"/>
  </node>
  <include file="$(find-pkg-share flexjoint)/launch/control.launch.xml">
    <arg name="params_file" value="$(var params_file)"/>
    <arg name="mode" value="$(var mode)"/>
    <arg name="bag" value="$(var bag)"/>
    <arg name="duration" value="$(var duration)"/>
    <arg name="namespace" value="$(var namespace)"/>
  </include>
</launch>
