--[[
vtol-sitl tilt-wing (vehicle_models/tiltwing.toml): the front (canard) rotors in fixed-wing flight.

ArduPlane stops the VTOL motors that are not in Q_TILT_MASK once a forward transition is complete
(tiltrotor.cpp, Tiltrotor::continuous_update; assisted flight aside). This vehicle has no level
fixed-wing trim without them: its wing reaches its maximum lift first. Put into the tilt mask
instead, ArduPilot would scale their thrust by 1/cos(tilt) in the transition as if they tilted,
and they do not.

So in fixed-wing flight that is not assisted this script drives them about the 26 m/s level trim
(wing rotors WING0, front rotors FRONT0, elevator +0.36), from the pitch moments there (per unit of
output: front rotors +57 rad/s^2, wing rotors -15, elevator +11; python -m sitl.ardupilot.derive,
which also finds the level trims with this law from 22 to 29 m/s, elevator +0.25..+0.39):
  front = FRONT0 + SLOPE (wing - WING0) + MIX elevator - KQ q
SLOPE cancels the wing rotors' nose-down moment as TECS moves their throttle; MIX (ArduPilot's
elevator output -1..1 about its trim, positive pitches up) adds half as much again to the elevator's
pitch moment; KQ damps the pitch rate q (rad/s, the AHRS's). The output moves at most SLEW_PER_S from
what they had at the hand-over. In every VTOL mode and in assisted flight ArduPilot's own VTOL
controller drives them and the script lets go: its override lapses after TIMEOUT_MS.
--]]
local FRONT_SERVOS = {1, 3}   -- SERVO1, SERVO3: quad-X motors 1 and 3 (SERVOn_FUNCTION 33, 35)
local K_MOTOR1 = 33           -- SRV_Channel::k_motor1: the hand-over starts from its output
local K_WING = {34, 36}       -- k_motor2, k_motor4: the wing rotors
local K_ELEVATOR = 19         -- SRV_Channel::k_elevator, scaled -4500..4500
local FRONT0 = 0.485          -- front rotors' output at the 26 m/s level trim
local WING0 = 0.607           -- wing rotors' output there
local SLOPE = 0.27            -- 15 / 57: the wing rotors' pitch moment over the front rotors'
local MIX = 0.10              -- per unit of elevator: 6 rad/s^2 beside the elevator's 11
local KQ = 0.05               -- per rad/s of pitch rate: 3 rad/s^2 per rad/s of damping
local SLEW_PER_S = 3.3        -- output per second: 0.08 to 0.5 in 0.13 s
local PERIOD_MS = 10
local TIMEOUT_MS = 50

local pwm_min = param:get("Q_M_PWM_MIN")
local pwm_max = param:get("Q_M_PWM_MAX")
local level = nil             -- the output now held, 0..1; nil: ArduPilot's own

local function update()
  if arming:is_armed() and not quadplane:in_vtol_mode() and not quadplane:in_assisted_flight() then
    if level == nil then
      local pwm = SRV_Channels:get_output_pwm(K_MOTOR1)
      level = pwm and math.max(0, (pwm - pwm_min) / (pwm_max - pwm_min)) or 0
      gcs:send_text(6, string.format("front rotors: fixed-wing, from %.2f", level))
    end
    local wing = 0
    for _, k in ipairs(K_WING) do
      local pwm = SRV_Channels:get_output_pwm(k) or pwm_min
      wing = wing + 0.5 * math.max(0, (pwm - pwm_min) / (pwm_max - pwm_min))
    end
    local e = math.max(-1, math.min(1, SRV_Channels:get_output_scaled(K_ELEVATOR) / 4500))
    local q = ahrs:get_gyro():y()
    local target = math.max(0, math.min(1, FRONT0 + SLOPE * (wing - WING0) + MIX * e - KQ * q))
    local step = SLEW_PER_S * PERIOD_MS * 0.001
    level = math.max(level - step, math.min(level + step, target))
    local pwm = math.floor(pwm_min + level * (pwm_max - pwm_min) + 0.5)
    for _, servo in ipairs(FRONT_SERVOS) do
      SRV_Channels:set_output_pwm_chan_timeout(servo - 1, pwm, TIMEOUT_MS)
    end
  elseif level ~= nil then
    level = nil
    gcs:send_text(6, "front rotors: VTOL controller")
  end
  return update, PERIOD_MS
end

gcs:send_text(6, "vtolsitl_tiltwing_front.lua running")
return update()
