#version 450
//
// Copyright 2025 Hillbot Inc.
// Copyright 2020-2024 UCSD SU Lab
// 
// Licensed under the Apache License, Version 2.0 (the "License");
// you may not use this file except in compliance with the License.
// You may obtain a copy of the License at:
// 
//     http://www.apache.org/licenses/LICENSE-2.0
// 
// Unless required by applicable law or agreed to in writing, software
// distributed under the License is distributed on an "AS IS" BASIS,
// WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
// See the License for the specific language governing permissions and
// limitations under the License.
//

layout (constant_id = 0) const int NUM_DIRECTIONAL_LIGHTS = 0;
layout (constant_id = 1) const int NUM_DIRECTIONAL_LIGHT_SHADOWS = 0;
layout (constant_id = 2) const int NUM_POINT_LIGHTS = 0;
layout (constant_id = 3) const int NUM_POINT_LIGHT_SHADOWS = 0;
layout (constant_id = 4) const int NUM_SPOT_LIGHTS = 0;
layout (constant_id = 5) const int NUM_SPOT_LIGHT_SHADOWS = 0;
layout (constant_id = 6) const int NUM_TEXTURED_LIGHT_SHADOWS = 0;

layout(set = 0, binding = 0) uniform CameraBuffer {
  mat4 viewMatrix;
  mat4 projectionMatrix;
  mat4 viewMatrixInverse;
  mat4 projectionMatrixInverse;
  float width;
  float height;
} cameraBuffer;

layout(set = 1, binding = 0) uniform ObjectTransformBuffer {
  mat4 modelMatrix;
} objectTransformBuffer;

layout(set = 1, binding = 1) uniform ObjectDataBuffer {
  uvec4 segmentation;
  float transparency;
  int shadeFlat;
} objectDataBuffer;

layout(set = 2, binding = 0) uniform MaterialBuffer {
  vec4 emission;
  vec4 baseColor;
  float fresnel;
  float roughness;
  float metallic;
  float transmission;
  float ior;
  float transmissionRoughness;
  int textureMask;
  int padding1;
  vec4 textureTransforms[6];
} materialBuffer;

layout(set = 2, binding = 1) uniform sampler2D colorTexture;
layout(set = 2, binding = 2) uniform sampler2D roughnessTexture;
layout(set = 2, binding = 3) uniform sampler2D normalTexture;
layout(set = 2, binding = 4) uniform sampler2D metallicTexture;
layout(set = 2, binding = 5) uniform sampler2D emissionTexture;
layout(set = 2, binding = 6) uniform sampler2D transmissionTexture;

#include "../common/lights.glsl"

layout(set = 3, binding = 0) uniform SceneBuffer {
  vec4 ambientLight;
  PointLight pointLights[10];
  DirectionalLight directionalLights[3];
  SpotLight spotLights[10];
  SpotLight texturedLights[1];
} sceneBuffer;

struct LightBuffer {
  mat4 viewMatrix;
  mat4 viewMatrixInverse;
  mat4 projectionMatrix;
  mat4 projectionMatrixInverse;
  int width;
  int height;
};

layout(set = 3, binding = 1) uniform ShadowBuffer {
  LightBuffer pointLightBuffers[60];
  LightBuffer directionalLightBuffers[3];
  LightBuffer spotLightBuffers[10];
  LightBuffer texturedLightBuffers[1];
} shadowBuffer;

layout(set = 3, binding = 2) uniform samplerCube samplerPointLightDepths[10];
layout(set = 3, binding = 3) uniform sampler2D samplerDirectionalLightDepths[3];
layout(set = 3, binding = 4) uniform sampler2D samplerSpotLightDepths[10];
layout(set = 3, binding = 5) uniform sampler2D samplerTexturedLightDepths[1];
layout(set = 3, binding = 6) uniform sampler2D samplerTexturedLightTextures[1];
// No samplerEnvironment / samplerBRDFLUT here (SAPIEN's default pack declares them at bindings 7
// and 8): this shader samples neither, and a pack that declares samplerBRDFLUT makes svulkan2
// compute its BRDF lookup table on the first picture of every process — ~9 s on lavapipe (py-spy:
// 92 % of the first picture in generateBRDFLUT). Without them the first picture takes ~0.9 s and
// every image is identical (checked pixel for pixel; scripts/behaviour_fingerprint.py).

vec4 world2camera(vec4 pos) {
  return cameraBuffer.viewMatrix * pos;
}

layout(location = 0) in vec4 inPosition;
layout(location = 1) in flat uvec4 inSegmentation;
layout(location = 2) in vec3 inNormal;

layout(location = 0) out vec4 outColor;
layout(location = 1) out vec4 outPosition;
layout(location = 2) out uvec4 outSegmentation;

// imap's one-pass camera shader: Lambert shading from the ambient, directional and point lights
// (no shadows, no image-based lighting, no discard so that early depth testing stays on), and the
// camera-space position and segmentation written in the same pass. SAPIEN's default pack runs a
// G-buffer, a deferred-lighting and a composite pass with physically based shading; on lavapipe
// at 80x80 that dominated the step time.
void main() {
  vec3 albedo = materialBuffer.baseColor.rgb;
  vec3 n = normalize(inNormal);
  if (!gl_FrontFacing) n = -n;
  vec3 color = sceneBuffer.ambientLight.rgb * albedo;
  for (int i = 0; i < NUM_DIRECTIONAL_LIGHTS; ++i) {
    vec3 l = -normalize(mat3(cameraBuffer.viewMatrix) * sceneBuffer.directionalLights[i].direction.xyz);
    color += max(dot(n, l), 0.0) * sceneBuffer.directionalLights[i].emission.rgb * albedo;
  }
  for (int i = 0; i < NUM_POINT_LIGHTS; ++i) {
    vec3 l = world2camera(vec4(sceneBuffer.pointLights[i].position.xyz, 1.f)).xyz - inPosition.xyz;
    float d2 = max(dot(l, l), 1e-4);
    color += max(dot(n, normalize(l)), 0.0) / d2 * sceneBuffer.pointLights[i].emission.rgb * albedo;
  }
  color += materialBuffer.emission.rgb;
  outColor = vec4(clamp(pow(color, vec3(1 / 2.2)), vec3(0), vec3(1)), 1.0);
  outPosition = vec4(inPosition.xyz / inPosition.w, 1.0);
  outSegmentation = inSegmentation;
}
