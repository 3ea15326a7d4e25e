"""From received samples to a position and a clock bias.

Implements the paper's two-step positioning section: the dirty template (and
a leading-edge refinement) estimates each anchor's time of arrival; Bancroft's
closed form (or a known-height form) solves position and clock bias.

- ``toa`` -- ToA estimators behind one interface (:class:`ToaEstimator`), swappable by name.
- ``position`` -- Bancroft, the known-height closed form, Gauss-Newton refinement.
- ``bounds`` -- Cramer-Rao bound of the ToA and the position error bound.
- ``budget`` -- a site's link budget and position error bound along the robots' paths.
- ``params`` -- :class:`ReceiverParams`, every tuning value of the receiver chain,
  and :class:`EpochGeometry`, what an epoch's links are measured against.
- ``links`` -- stage 1: each link's symbol response, ToA and spectrum statistics.
- ``fixing`` -- stages 2-3: the first fix, the wild-link search and the subset search over several links.
- ``judging`` -- stages 4-5: each link judged by the detector, the fix settled without blocked links.
- ``receiver`` -- :func:`process_epoch`, the stages in the paper's order (the site's plan, if known,
  corrects the ranges and is what each link is judged against).
- ``tracking`` -- a Kalman filter of the robot's position from its odometry and its fixes.
"""
