within ;
model CartPole
  "Inverted pendulum on a cart: theta from upright, positive when the pole leans toward +x"
  // Same equations as plants/cartpole/model.c and plants/casadi_model.py:
  //   (M + m) der(v) + m l cos(theta) der(omega) - m l sin(theta) omega^2 = F + F_dist - b_cart v
  //   m l cos(theta) der(v) + (m l^2 + J) der(omega) - m g l sin(theta) = tau_dist - b_pole omega
  // solved for the accelerations by Cramer's rule, so that the model is an explicit ODE.
  parameter Real M(unit = "kg", min = 0) = 1.0 "cart mass";
  parameter Real m(unit = "kg", min = 0) = 0.1 "pole mass";
  parameter Real l(unit = "m", min = 0) = 0.5 "distance from the pivot to the pole's centre of mass";
  parameter Real J(unit = "kg.m2", min = 0) = 0.0 "pole inertia about its centre of mass";
  parameter Real b_cart(unit = "N.s/m", min = 0) = 0.0 "viscous friction of the cart";
  parameter Real b_pole(unit = "N.m.s/rad", min = 0) = 0.0 "viscous friction at the pivot";
  parameter Real g(unit = "m/s2") = 9.81 "gravitational acceleration";
  input Real F(unit = "N") "control force on the cart";
  input Real F_dist(unit = "N") "disturbance force on the cart";
  input Real tau_dist(unit = "N.m") "disturbance torque at the pivot";
  output Real x(unit = "m", start = 0, fixed = true) "cart position";
  output Real v(unit = "m/s", start = 0, fixed = true) "cart velocity";
  output Real theta(unit = "rad", start = 0, fixed = true) "pole angle from upright";
  output Real omega(unit = "rad/s", start = 0, fixed = true) "pole angular velocity";
equation
  // Explicit ODE (no algebraic variables), with
  //   a12 = m l cos(theta),  det = (M + m) (m l^2 + J) - a12^2,
  //   r1 = F + F_dist - b_cart v + m l sin(theta) omega^2,
  //   r2 = tau_dist - b_pole omega + m g l sin(theta):
  //   der(v) = ((m l^2 + J) r1 - a12 r2) / det,  der(omega) = ((M + m) r2 - a12 r1) / det.
  der(x) = v;
  der(v) = ((m * l ^ 2 + J) * (F + F_dist - b_cart * v + m * l * sin(theta) * omega ^ 2)
            - m * l * cos(theta) * (tau_dist - b_pole * omega + m * g * l * sin(theta)))
           / ((M + m) * (m * l ^ 2 + J) - (m * l * cos(theta)) ^ 2);
  der(theta) = omega;
  der(omega) = ((M + m) * (tau_dist - b_pole * omega + m * g * l * sin(theta))
                - m * l * cos(theta) * (F + F_dist - b_cart * v + m * l * sin(theta) * omega ^ 2))
               / ((M + m) * (m * l ^ 2 + J) - (m * l * cos(theta)) ^ 2);
end CartPole;
